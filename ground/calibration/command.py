"""`hil calibrate RUN.mcap --out DIR`: the calibration, its truth for scoring, and the three files."""
from __future__ import annotations

import sys
from pathlib import Path

from icd.errors import HilError

from ground.calibration import calibrate
from ground.calibration.filter import FilterSettings
from ground.calibration.output import fsw_params_text, write_json, write_report
from ground.calibration.truth import read_truth


def run_calibrate(mcap: Path, out: Path, tag_source: str, compare: list[Path], estimate_offset: bool = True) -> int:
    """0 done, 2 a recording that cannot be calibrated (the message names it)."""
    settings = FilterSettings(estimate_offset=estimate_offset)
    try:
        cal = _scored(mcap, tag_source, settings)
        others = [_scored(path, tag_source, settings) for path in compare]
    except (HilError, ValueError, OSError) as err:
        print(f"hil: cannot calibrate: {err}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    write_json(cal, out / "calibration.json")
    (out / "fsw_params.toml").write_text(fsw_params_text(cal))
    write_report(cal, out / "report.html", others)
    for name in ("calibration.json", "fsw_params.toml", "report.html"):
        print(f"hil: {name.split('.')[0]}: {out / name}")
    if cal.truth is not None:
        z = cal.z_scores()
        print(f"hil: against the emulator's truth: largest |error| {abs(z).max():.2f} sigma, "
              f"NEES {float((z ** 2).sum()):.1f} over {len(z)} parameters")
    return 0


def _scored(path: Path, tag_source: str, settings: FilterSettings):
    cal = calibrate(path, tag_source, settings)
    if cal.profile_text:
        cal.truth = read_truth(path, cal.profile_text, cal.imu_pull_seq, cal.imu_tag)
    return cal
