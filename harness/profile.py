"""Test profiles: TOML data, validated here. Errors name the file and the field."""
from __future__ import annotations

import difflib
import importlib.resources
import math
import tomllib
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from devices.motion import ramp_pieces
from harness.metrics import METRICS
from icd import flight_params
from icd.errors import HilError
from icd.messages import TRACKER_COV_LSB_RAD2

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]


class ProfileError(HilError, ValueError):
    """A profile that cannot be used; the message names the file and the field."""


MAX_MET_S = 2**32 - 1          # the ICD carries MET seconds as u32 (SYNC, ACK, FSW_SECOND)


class _Section(BaseModel):
    # NaN and infinity are refused in every float field: each would only fail later, far from here
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class RunSection(_Section):
    name: str
    description: str = ""
    duration_s: float = Field(ge=1.0, le=1e8)        # at least one major frame
    start_met: int = Field(default=10_000, ge=0, lt=MAX_MET_S)
    seed: int = Field(default=1, ge=0)          # numpy's SeedSequence takes non-negative seeds

    @model_validator(mode="after")
    def _ends_within_met(self):
        if self.start_met + self.duration_s > MAX_MET_S:
            raise ValueError(f"start_met + duration_s must stay below {MAX_MET_S} (MET seconds are u32)")
        return self


class ScoringSection(_Section):
    warmup_s: float = Field(default=0.0, ge=0)
    attitude_warmup_s: float | None = Field(default=None, ge=0)   # attitude metrics; None: warmup_s


class ImuClockSection(_Section):
    rate_error_ppm: float = Field(default=-50.0, ge=-1000, le=1000)   # negative: IMU slow, 99-message seconds first
    wander_ppm: float = Field(default=0.5, ge=0, le=100)             # amplitude of the thermal wander of the rate
    wander_period_s: float = Field(default=10_800.0, gt=0)
    wander_phase_deg: float = 0.0
    initial_phase_s: float = Field(default=0.0045, ge=0, lt=0.01)  # first sample after start_met
    initial_count: int = Field(default=0, ge=0)   # IMU count of the first sample
    latency_s: float = Field(default=0.0005, ge=0)
    put_jitter_s: float = Field(default=1.1e-4, ge=0)   # mean of the exponential put delay
    put_jitter_max_s: float = Field(default=0.004, ge=0, lt=0.009)


class BusSection(_Section):
    pull_jitter_s: float = Field(default=2.0e-5, ge=0, le=0.001)   # 1-sigma, Gaussian: pulls keep their 10 ms slots
    first_pull_delay_s: float = Field(default=0.0008, ge=0, lt=0.005)
    met_resolution_s: float = Field(default=1.0e-6, ge=0)  # MET as the flight computer reads it


class Segment(_Section):
    duration_s: float = Field(gt=0)
    rate_deg_s: Vec3


class StructuralModeSection(_Section):
    """A lightly damped structural mode rung by the turns' rate steps (devices.structural_mode)."""
    frequency_hz: float = Field(gt=0, lt=5.0)      # below the 10 Hz trackers' Nyquist frequency
    damping_ratio: float = Field(gt=0, lt=1)
    gain: Vec3     # per body axis: at a rate step d_omega the mode's rate jumps by -gain d_omega


class MotionSection(_Section):
    initial_attitude: Vec4 = (0.0, 0.0, 0.0, 1.0)
    segments: tuple[Segment, ...] = (Segment(duration_s=1e9, rate_deg_s=(0.0, 360.0 / 12_600.0, 0.0)),)
    structural_mode: StructuralModeSection | None = None
    max_accel_deg_s2: float | None = Field(default=None, gt=0)   # None: rates step; else linear ramps

    @model_validator(mode="after")
    def _ramps_fit(self):
        if self.max_accel_deg_s2 is not None:         # the ramps' own rules (devices.motion)
            ramp_pieces(0.0, np.array([s.duration_s for s in self.segments]),
                        np.radians([s.rate_deg_s for s in self.segments]), math.radians(self.max_accel_deg_s2))
        return self

    @model_validator(mode="after")
    def _unit_quaternion(self):
        norm = sum(c * c for c in self.initial_attitude) ** 0.5
        if abs(norm - 1.0) > 1e-6:
            raise ValueError(f"'initial_attitude' must be a unit quaternion (norm {norm:.6g})")
        return self


class GyroFailure(_Section):
    gyro: Literal["A", "B", "C", "D"]
    at_s: float = Field(ge=0)               # seconds after start
    mode: Literal["dead", "stuck", "noisy"]
    noise_factor: float = Field(default=100.0, gt=0)   # for "noisy": ARW multiplied by this
    until_s: float | None = Field(default=None, gt=0)  # seconds after start when it ends; None: permanent

    @model_validator(mode="after")
    def _ends_after_it_starts(self):
        if self.until_s is not None and self.until_s <= self.at_s:
            raise ValueError(f"'until_s' ({self.until_s:g}) must be greater than 'at_s' ({self.at_s:g})")
        return self


class GyroSection(_Section):
    bias_deg_h: Vec4 = (0.55, -0.043, 0.04, -0.033)            # Table 8, Sept 2004
    scale_factor_ppm: Vec4 = (209.11, 357.1, 480.35, 303.6)   # Table 9, Sept 2004
    asym_scale_factor_ppm: Vec4 = (5.0, -3.0, 4.0, -6.0)
    misalignment_arcsec: tuple[tuple[float, float], ...] = ((480, -272), (438, 308), (839, 266), (839, -302))
    arw_deg_rt_h: float = Field(default=0.0003, ge=0)
    brw_deg_h_rt_h: float = Field(default=0.0005, ge=0)
    counter_start: Vec4 = (0.0, 0.0, 0.0, 0.0)   # power-up counter values, counts
    failures: tuple[GyroFailure, ...] = ()
    ppsm: Literal["A", "B"] = "A"


class AccelSection(_Section):
    bias_ug: Vec4 = (40.0, -25.0, 30.0, -15.0)
    scale_factor_ppm: Vec4 = (150.0, -120.0, 90.0, -60.0)
    noise_ug_rt_hz: float = Field(default=30.0, ge=0)
    specific_force_m_s2: Vec3 = (0.0, 0.0, 0.0)
    counter_start: Vec4 = (0.0, 0.0, 0.0, 0.0)


class TrackerSection(_Section):
    enabled: bool = True
    noise_cross_arcsec: float = Field(default=4.5, ge=0)    # 1-sigma about each cross-boresight axis
    noise_about_arcsec: float = Field(default=41.0, ge=0)   # 1-sigma about the boresight
    latency_s: float = Field(default=0.1, ge=0, lt=0.5)
    misalignment_arcsec: Vec3 = (0.0, 0.0, 0.0)            # true - nominal, in tracker axes
    cov_lsb_rad2: Vec3 = TRACKER_COV_LSB_RAD2               # covariance quantisation step per term (ICD)
    cov_bias_rad2: Vec3 = (0.0, 0.0, 0.0)                  # offset subtracted before quantising
    reported_sigma_scale: float = Field(default=1.0, gt=0)  # tracker's own sigma vs. its true noise
    reported_sigma_spread: float = Field(default=0.0, ge=0)  # relative 1-sigma of that estimate
    outages: tuple[tuple[float, float], ...] = ()          # [start_s, end_s) after start: invalid


class TrackersSection(_Section):
    ast1: TrackerSection = TrackerSection()
    ast2: TrackerSection = TrackerSection(enabled=False, misalignment_arcsec=(1333.4, -640.9, -428.3))


class FaultsSection(_Section):
    """Faults injected into downlink data messages (never into SYNC/STOP: the lockstep channel).
    Each message gets at most one, with these probabilities, the same messages on every link
    (harness.links.DownlinkFaults)."""
    corrupt_probability: float = Field(default=0.0, ge=0, le=1)
    drop_probability: float = Field(default=0.0, ge=0, le=1)
    duplicate_probability: float = Field(default=0.0, ge=0, le=1)
    garbage_probability: float = Field(default=0.0, ge=0, le=1)   # serial: junk bytes before a frame
    link_loss_at_s: float | None = Field(default=None, ge=0)     # seconds after start: the link is cut for good

    @model_validator(mode="after")
    def _one_fault_per_message(self):
        total = self.corrupt_probability + self.drop_probability + self.duplicate_probability + self.garbage_probability
        if total > 1:
            raise ValueError(f"the four probabilities add up to {total:g}: a message takes one fault at most")
        return self


class DispersionsSection(_Section):
    """Per-seed draws for Monte Carlo (harness.dispersions): 1-sigma Gaussian offsets added to the
    nominal device errors above (per gyro / per term), and uniform timing ranges (*_uniform)."""
    gyro_bias_deg_h: float = Field(default=0.0, ge=0)
    gyro_scale_factor_ppm: float = Field(default=0.0, ge=0)
    gyro_asym_scale_factor_ppm: float = Field(default=0.0, ge=0)
    gyro_misalignment_arcsec: float = Field(default=0.0, ge=0)      # each du, dv
    tracker_misalignment_arcsec: float = Field(default=0.0, ge=0)   # each axis of each tracker
    imu_clock_rate_error_ppm: float = Field(default=0.0, ge=0)
    initial_attitude_deg: float = Field(default=0.0, ge=0)          # each axis, about the nominal
    # Clock and bus timing, drawn uniformly in [low, high] and replacing the nominal value (the
    # corrector must hold over the whole range, not about a nominal point):
    imu_clock_rate_error_abs_ppm_uniform: tuple[float, float] | None = None   # magnitude; the sign is drawn too
    put_jitter_s_uniform: tuple[float, float] | None = None         # imu_clock.put_jitter_s
    first_pull_delay_s_uniform: tuple[float, float] | None = None   # bus.first_pull_delay_s
    initial_phase_s_uniform: tuple[float, float] | None = None      # imu_clock.initial_phase_s

    @model_validator(mode="after")
    def _ranges_inside_their_fields(self):
        ceilings = {"imu_clock_rate_error_abs_ppm_uniform": 1000.0, "put_jitter_s_uniform": 0.009,
                    "first_pull_delay_s_uniform": 0.005, "initial_phase_s_uniform": 0.01}
        for name, ceiling in ceilings.items():    # a draw lies in [low, high): below an exclusive ceiling
            r = getattr(self, name)
            if r is not None and not (0.0 <= r[0] <= r[1] <= ceiling and r[0] < ceiling):
                raise ValueError(f"'{name}' must be [low, high] with 0 <= low <= high <= {ceiling:g}")
        return self


EA_SPIN_DEG_S = 360.0 / 12_600.0          # one revolution per 3.5 h


class ClosedLoopSection(_Section):
    """The closed loop: the dynamics (dynamics.messenger_like) are the truth, the FSW's 50 Hz wheel
    and thruster commands drive them; [motion] gives only the initial attitude and the first
    segment's rate as the initial body rate."""
    ea_spin_deg_s: float = Field(default=EA_SPIN_DEG_S, ge=-1.0, le=1.0)   # EA: about the Sun axis (+Y)
    initial_mode: Literal["ea", "inertial"] = "ea"
    sun_direction: Vec3 | None = None      # inertial unit vector to the Sun; None: -Y body at the start
    initial_wheel_speed_rad_s: Vec4 = (100.0, -100.0, 100.0, -100.0)   # null-space bias: no net momentum
    sun_sensor_noise_deg: float = Field(default=0.02, ge=0)


class Command(_Section):
    """One entry of the ground-command timeline: exactly one of bias_estimation, mode, tcm_dv_m_s."""
    at_s: float = Field(ge=0)                       # seconds after start_met
    bias_estimation: bool | None = None
    mode: Literal["ea", "inertial"] | None = None
    tcm_dv_m_s: float | None = Field(default=None, gt=0, le=100)   # TCM start: burn to this dV
    tcm_max_burn_s: float = Field(default=600.0, gt=0)

    @model_validator(mode="after")
    def _one_command(self):
        given = [k for k in ("bias_estimation", "mode", "tcm_dv_m_s") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError("give exactly one of 'bias_estimation', 'mode' or 'tcm_dv_m_s'")
        return self


class Criterion(_Section):
    metric: str
    max: float | None = None
    min: float | None = None
    name: str | None = None

    @model_validator(mode="after")
    def _one_limit(self):
        if (self.max is None) == (self.min is None):
            raise ValueError("give exactly one of 'max' or 'min'")
        return self

    @property
    def label(self) -> str:
        return self.name or f"{self.metric} {'<=' if self.max is not None else '>='} {self.limit:g}"

    @property
    def limit(self) -> float:
        return self.max if self.max is not None else self.min

    def passes(self, value: float) -> bool:
        return value <= self.max if self.max is not None else value >= self.min


class Profile(_Section):
    run: RunSection
    scoring: ScoringSection = ScoringSection()
    imu_clock: ImuClockSection = ImuClockSection()
    bus: BusSection = BusSection()
    motion: MotionSection = MotionSection()
    gyros: GyroSection = GyroSection()
    accels: AccelSection = AccelSection()
    trackers: TrackersSection = TrackersSection()
    faults: FaultsSection = FaultsSection()
    dispersions: DispersionsSection | None = None
    closed_loop: ClosedLoopSection | None = None
    commands: tuple[Command, ...] = ()
    fsw_params: dict[str, float | list[float]] = {}
    criteria: tuple[Criterion, ...] = ()
    source: str = ""   # the TOML text, kept for the record
    path: str = ""

    @model_validator(mode="after")
    def _commands_need_the_loop(self):
        if self.commands and self.closed_loop is None:
            raise ValueError("commands: ground commands need a [closed_loop] section (an open-loop FSW gets none)")
        return self

    @model_validator(mode="after")
    def _mode_needs_scripted_motion(self):
        if self.motion.structural_mode is not None and self.closed_loop is not None:
            raise ValueError("motion.structural_mode: rung by scripted rate steps; the closed loop's dynamics "
                             "(dynamics/) have no flexible mode")
        return self

    @model_validator(mode="after")
    def _scoreable(self):
        if (why := self.too_short()) is not None:
            raise ValueError(f"run.duration_s: {why}")
        return self

    def too_short(self, duration_s: float | None = None) -> str | None:
        """Why a run of duration_s (default: the profile's) could score none of the criteria, or None."""
        duration = self.run.duration_s if duration_s is None else duration_s
        warmup = self.scoring.warmup_s
        if self.criteria and duration <= warmup:
            return (f"the run's {duration:g} s of MET end within the {warmup:g} s scoring warm-up "
                    f"([scoring] warmup_s): no criterion could be scored; run longer than {warmup:g} s")
        return None

    @field_validator("criteria")
    @classmethod
    def _known_metrics(cls, criteria):
        for k, criterion in enumerate(criteria):
            metric = METRICS.get(criterion.metric)
            if metric is None:
                close = difflib.get_close_matches(criterion.metric, METRICS, n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else " (docs/METRICS.md lists them)"
                raise ValueError(f"criteria[{k}].metric: no metric '{criterion.metric}'{hint}")
            if not metric.scalar:
                raise ValueError(f"criteria[{k}].metric: '{criterion.metric}' is a histogram, not a number")
        return criteria

    @field_validator("fsw_params", mode="before")
    @classmethod
    def _finite_fsw_params(cls, params):
        """Named here (the type check alone would report a union branch, not the key)."""
        for key, value in (params.items() if isinstance(params, dict) else ()):
            numbers = [v for v in (value if isinstance(value, list) else [value]) if isinstance(v, float)]
            if not all(map(math.isfinite, numbers)):
                raise ValueError(f"'{key}': NaN or infinity is not a flight parameter")
        if isinstance(params, dict):
            flight_params.check(params)
        return params


def parse_profile(text: str, path: str = "<string>") -> Profile:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ProfileError(f"{path}: not valid TOML: {err}") from None
    for reserved in ("source", "path"):
        if reserved in data:
            raise ProfileError(f"{path}: field '{reserved}' is reserved")
    try:
        return Profile(**data, source=text, path=path)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(part) for part in first["loc"])
        message = first["msg"].removeprefix("Value error, ")
        raise ProfileError(f"{path}: " + (f"field '{where}': " if where else "") + message
                           + (f" ({len(err.errors()) - 1} more)" if len(err.errors()) > 1 else "")) from None


def shipped_profiles() -> dict[str, Path]:
    """The profiles installed with the bench (profiles/ of the repository), by name."""
    folder = importlib.resources.files("harness") / "profiles"
    if not folder.is_dir():
        return {}
    return {Path(item.name).stem: Path(str(item)) for item in folder.iterdir() if item.name.endswith(".toml")}


def resolve_profile(path_or_name: str | Path) -> Path:
    """A path as given if it exists; otherwise a bare name (with or without .toml) of a shipped profile."""
    path = Path(path_or_name)
    if path.exists() or path.parent != Path("."):
        return path
    shipped = shipped_profiles()
    name = path.stem if path.suffix == ".toml" else path.name
    if name in shipped:
        return shipped[name]
    raise ProfileError(f"{path}: no such file, and no shipped profile of that name "
                       f"(shipped: {', '.join(sorted(shipped)) or 'none'})")


def load_profile(path_or_name: str | Path) -> Profile:
    """A profile from a TOML file, or a shipped profile by name (`paper_burst`)."""
    path = resolve_profile(path_or_name)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as err:
        raise ProfileError(f"{path}: cannot read: {err.strerror}") from None
    except UnicodeDecodeError as err:
        raise ProfileError(f"{path}: not UTF-8 text (byte {err.start}): a profile is a TOML file") from None
    return parse_profile(text, str(path))
