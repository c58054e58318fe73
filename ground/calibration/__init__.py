"""Ground calibration of the IMU and trackers from a recorded calibration maneuver:
`calibrate(path)` reads the telemetry (ground.telemetry), runs the alignment filter
(ground.calibration.filter) and returns each parameter's estimate and 1-sigma, with each tracker's
time offset found the paper's way too (ground.calibration.time_sync); `truth.read_truth`
reads the emulator's values afterwards, for scoring only; `output` writes calibration.json,
fsw_params.toml and report.html."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ground.calibration.filter import AlignmentFilter, FilterResult, FilterSettings
from ground.calibration.model import param_info
from ground.calibration.time_sync import TimeSync, rate_alignment
from ground.telemetry import read_calibration_data

# A parameter whose posterior sigma is above this fraction of its prior's was not observed by the
# maneuvers: the estimate is the prior's, and the report says so.
UNOBSERVED_FRACTION = 0.5


@dataclass
class Calibration:
    recording: Path
    tag_source: str
    names: list[str]
    units: list[str]
    estimate: np.ndarray          # display units (arcsec, ppm, deg/h, s)
    sigma: np.ndarray
    prior_sigma: np.ndarray
    cov: np.ndarray               # display units
    residual_rms_arcsec: dict[str, list[float]]
    measurements: dict[str, int]
    iterations: int
    duration_s: float
    truth: np.ndarray | None = None          # emulator values, read afterwards (scoring only)
    profile_text: str = field(default="", repr=False)
    imu_tag: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)       # the tags used
    imu_pull_seq: np.ndarray = field(default_factory=lambda: np.zeros(0, int), repr=False)
    time_sync: dict[str, TimeSync | str] = field(default_factory=dict)   # per tracker: result or why none

    @property
    def estimated(self) -> np.ndarray:
        """False for a parameter held at its prior by choice (the offset with --no-offset)."""
        return self.prior_sigma > 1e-6

    @property
    def observed(self) -> np.ndarray:
        return self.estimated & (self.sigma < UNOBSERVED_FRACTION * self.prior_sigma)

    def value(self, name: str) -> float:
        return float(self.estimate[self.names.index(name)])

    def z_scores(self) -> np.ndarray:
        """(estimate - truth) / sigma of the estimated parameters."""
        if self.truth is None:
            raise ValueError("no truth read for this calibration")
        return ((self.estimate - self.truth) / self.sigma)[self.estimated]


def calibrate(path: str | Path, tag_source: str = "imu", settings: FilterSettings = FilterSettings()) -> Calibration:
    data = read_calibration_data(path, tag_source)
    result: FilterResult = AlignmentFilter(settings).run(data)
    info = param_info()
    scale = np.array([i.scale for i in info])
    cov = result.cov / np.outer(scale, scale)
    return Calibration(Path(path), tag_source, [i.name for i in info], [i.unit for i in info], result.p / scale,
                       np.sqrt(np.diag(cov)), np.sqrt(np.diag(result.prior_cov)) / scale, cov,
                       {k: v.tolist() for k, v in result.residual_rms_arcsec.items()}, result.measurements,
                       result.iterations, data.duration_s, profile_text=data.profile_text,
                       imu_tag=data.imu_tag, imu_pull_seq=data.imu_pull_seq,
                       time_sync={name: _time_sync(data, name, settings) for name in data.trackers})


def _time_sync(data, tracker: str, settings: FilterSettings) -> TimeSync | str:
    """The paper's rate alignment, beside the filter's offset; why not, where the data cannot give it."""
    try:
        return rate_alignment(data, tracker, settings.tracker_cross_arcsec, settings.tracker_about_arcsec)
    except ValueError as err:
        return str(err)
