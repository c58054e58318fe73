"""What a verdict must not hide (summary.json "notes", the report's banner, the console): an FSW
flying with a gyro calibration other than the gyros' true errors, and consistency figures the
scoring computed and found failing while no criterion of the profile judges them."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from harness.profile import Criterion, Profile

GAP_ARCSEC, GAP_PPM = 1.0, 1.0          # below these a loaded calibration counts as the truth
FRACTION_3SIGMA_MIN = 0.9               # a consistent filter keeps ~99.7 % inside its 3-sigma
CONSISTENCY = (("nees", "NEES of attitude and gyro bias"), ("nees_attitude", "attitude NEES"),
               ("nis", "tracker NIS"))
FRACTIONS = (("bias_within_3sigma_fraction", "gyro bias errors inside the filter's 3-sigma"),
             ("attitude_within_3sigma_fraction", "attitude errors inside the filter's 3-sigma"))


@dataclass(frozen=True)
class CalibrationGap:
    """How far the gyro calibration in [fsw_params] is from the gyros' true errors."""
    misalignment_arcsec: float    # largest |true - loaded| du or dv
    scale_ppm: float              # largest |true - loaded| symmetric or asymmetric scale factor

    @classmethod
    def of(cls, profile: Profile) -> CalibrationGap:
        p, g = profile.fsw_params, profile.gyros
        loaded = lambda key, n: np.asarray(p.get(key, np.zeros(n)), float).ravel()   # noqa: E731
        mis = np.abs(np.ravel(g.misalignment_arcsec) - loaded("gyro_misalignment_arcsec", 8)).max()
        scale = max(np.abs(np.asarray(g.scale_factor_ppm) - loaded("gyro_scale_factor_ppm", 4)).max(),
                    np.abs(np.asarray(g.asym_scale_factor_ppm) - loaded("gyro_asym_scale_factor_ppm", 4)).max())
        return cls(float(mis), float(scale))

    @property
    def uncalibrated(self) -> bool:
        return self.misalignment_arcsec > GAP_ARCSEC or self.scale_ppm > GAP_PPM

    def metrics(self) -> dict[str, float]:
        return {"gyro_calibration_gap_arcsec": self.misalignment_arcsec, "gyro_calibration_gap_ppm": self.scale_ppm}


def notes(metrics: dict, criteria: Sequence[Criterion], gap: CalibrationGap | None) -> list[str]:
    judged = {c.metric for c in criteria}
    out = []
    if gap is not None and gap.uncalibrated:
        out.append(f"uncalibrated FSW: its [fsw_params] gyro calibration is up to {gap.misalignment_arcsec:.4g} arcsec "
                   f"and {gap.scale_ppm:.4g} ppm from the gyros' true errors; its bias truth includes that error "
                   "times the body rate")
    for prefix, what in CONSISTENCY:
        failed = metrics.get(f"{prefix}_samples") and metrics.get(f"{prefix}_mean_in_effective_bounds") == 0
        if failed and not any(m.startswith(prefix + "_") for m in judged):
            low, high, mean = (metrics[f"{prefix}_{k}"] for k in ("effective_bound_low", "effective_bound_high", "mean"))
            reading = "overconfident: errors larger than its covariance" if mean > high else \
                "conservative: covariance larger than its errors"
            out.append(f"{what} mean {mean:.4g} outside its 95 % interval [{low:.4g}, {high:.4g}], {reading} "
                       "(no criterion of this profile judges it)")
    for name, what in FRACTIONS:
        value = metrics.get(name)
        if value is not None and value < FRACTION_3SIGMA_MIN and name not in judged:
            out.append(f"{what}: {100 * value:.3g} % (a consistent filter: about 99.7 %; no criterion judges it)")
    return out
