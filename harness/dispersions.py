"""Per-seed device draws for Monte Carlo, and the derived truths scoring needs.

`disperse(profile, seed)` adds Gaussian draws (the profile's [dispersions] 1-sigma values) to the
nominal device errors. All 30 standard normals are drawn in one fixed layout from a stream of
their own (SeedSequence(seed, spawn_key=(DISPERSION_KEY,))), so a seed always gives the same
devices, and the scenario's own noise streams (SeedSequence(seed).spawn) are untouched. The
uniform timing draws (*_uniform: clock rate, put jitter, first-pull delay, clock phase) come from
a second stream of their own, so adding them changed no Gaussian draw.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from devices.gyro_model import misaligned_axes
from harness.profile import Profile
from icd.geometry import TRACKER_ALIGNMENTS

DISPERSION_KEY = 0x0D15
ARCSEC = np.pi / 648_000.0
_LAYOUT = (("gyro_bias_deg_h", 4), ("gyro_scale_factor_ppm", 4), ("gyro_asym_scale_factor_ppm", 4),
           ("gyro_misalignment_arcsec", 8), ("ast1_misalignment_arcsec", 3), ("ast2_misalignment_arcsec", 3),
           ("imu_clock_rate_error_ppm", 1), ("initial_attitude_deg", 3))


UNIFORM_LAYOUT = ("rate_sign", "imu_clock_rate_error_abs_ppm_uniform", "put_jitter_s_uniform",
                  "first_pull_delay_s_uniform", "initial_phase_s_uniform")


def uniform_draws(seed: int) -> dict[str, float]:
    """The seed's U(0, 1) draws for the timing ranges, by name (fixed layout)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(DISPERSION_KEY, 1)))
    return dict(zip(UNIFORM_LAYOUT, rng.random(len(UNIFORM_LAYOUT)).tolist()))


def _timing(profile: Profile, seed: int) -> tuple[dict, dict, dict[str, list[float]]]:
    """(imu_clock updates, bus updates, drawn values) of the *_uniform ranges given."""
    d, u = profile.dispersions, uniform_draws(seed)
    pick = lambda name: (lambda lo, hi: lo + u[name] * (hi - lo))(*getattr(d, name))
    clock, bus = {}, {}
    if d.imu_clock_rate_error_abs_ppm_uniform is not None:
        sign = 1.0 if u["rate_sign"] >= 0.5 else -1.0
        clock["rate_error_ppm"] = sign * pick("imu_clock_rate_error_abs_ppm_uniform")
    if d.put_jitter_s_uniform is not None:
        clock["put_jitter_s"] = pick("put_jitter_s_uniform")
    if d.initial_phase_s_uniform is not None:
        clock["initial_phase_s"] = pick("initial_phase_s_uniform")
    if d.first_pull_delay_s_uniform is not None:
        bus["first_pull_delay_s"] = pick("first_pull_delay_s_uniform")
    drawn = {f"imu_clock.{k}": [v] for k, v in clock.items()} | {f"bus.{k}": [v] for k, v in bus.items()}
    return clock, bus, drawn


def standard_draws(seed: int) -> dict[str, np.ndarray]:
    """The seed's standard normals, by quantity (fixed layout: one dispersion never shifts another)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(DISPERSION_KEY,)))
    flat = rng.standard_normal(sum(n for _, n in _LAYOUT))
    out, at = {}, 0
    for name, n in _LAYOUT:
        out[name], at = flat[at:at + n], at + n
    return out


def _tuple(values: np.ndarray) -> tuple:
    return tuple(float(v) for v in values)


def disperse(profile: Profile, seed: int) -> tuple[Profile, dict[str, list[float]]]:
    """(profile with this seed's devices, the drawn offsets). No [dispersions]: unchanged, {}."""
    d = profile.dispersions
    if d is None:
        return profile, {}
    z = standard_draws(seed)
    g, t = profile.gyros, profile.trackers
    offsets = {"gyro_bias_deg_h": d.gyro_bias_deg_h * z["gyro_bias_deg_h"],
               "gyro_scale_factor_ppm": d.gyro_scale_factor_ppm * z["gyro_scale_factor_ppm"],
               "gyro_asym_scale_factor_ppm": d.gyro_asym_scale_factor_ppm * z["gyro_asym_scale_factor_ppm"],
               "gyro_misalignment_arcsec": d.gyro_misalignment_arcsec * z["gyro_misalignment_arcsec"],
               "ast1_misalignment_arcsec": d.tracker_misalignment_arcsec * z["ast1_misalignment_arcsec"],
               "ast2_misalignment_arcsec": d.tracker_misalignment_arcsec * z["ast2_misalignment_arcsec"],
               "imu_clock_rate_error_ppm": d.imu_clock_rate_error_ppm * z["imu_clock_rate_error_ppm"],
               "initial_attitude_deg": d.initial_attitude_deg * z["initial_attitude_deg"]}
    mis = np.asarray(g.misalignment_arcsec, float).reshape(4, 2) + offsets["gyro_misalignment_arcsec"].reshape(4, 2)
    gyros = g.model_copy(update={
        "bias_deg_h": _tuple(np.add(g.bias_deg_h, offsets["gyro_bias_deg_h"])),
        "scale_factor_ppm": _tuple(np.add(g.scale_factor_ppm, offsets["gyro_scale_factor_ppm"])),
        "asym_scale_factor_ppm": _tuple(np.add(g.asym_scale_factor_ppm, offsets["gyro_asym_scale_factor_ppm"])),
        "misalignment_arcsec": tuple(_tuple(row) for row in mis)})
    trackers = t.model_copy(update={
        name: getattr(t, name).model_copy(update={"misalignment_arcsec": _tuple(
            np.add(getattr(t, name).misalignment_arcsec, offsets[f"{name}_misalignment_arcsec"]))})
        for name in ("ast1", "ast2")})
    clock_timing, bus_timing, drawn = _timing(profile, seed)
    clock = profile.imu_clock.model_copy(update={
        "rate_error_ppm": clock_timing.pop("rate_error_ppm", profile.imu_clock.rate_error_ppm)
        + float(offsets["imu_clock_rate_error_ppm"][0]), **clock_timing})
    bus = profile.bus.model_copy(update=bus_timing)
    q0 = Rotation.from_quat(profile.motion.initial_attitude) * Rotation.from_rotvec(
        np.radians(offsets["initial_attitude_deg"]))
    motion = profile.motion.model_copy(update={"initial_attitude": _tuple(q0.as_quat())})
    dispersed = profile.model_copy(update={"gyros": gyros, "trackers": trackers, "imu_clock": clock,
                                           "bus": bus, "motion": motion})
    return dispersed, {k: v.tolist() for k, v in offsets.items()} | drawn


def body_bias_deg_h(gyro_bias_deg_h: np.ndarray, true_axes: np.ndarray, use: np.ndarray,
                    scale: np.ndarray | None = None) -> np.ndarray:
    """Body-frame bias a gyro set shows: least squares of the true gyro biases on the TRUE input
    axes of the gyros in use (NaN with fewer than 3). What a calibrated FSW's filter converges to:
    it divides each gyro's output, bias included, by its scale (1 + sf + asf sign(rate)), so with
    `scale` given the biases are divided by it too (0.55 deg/h x 214 ppm on gyro A: 1e-4 deg/h)."""
    use = np.asarray(use, bool)
    if use.sum() < 3:
        return np.full(3, np.nan)
    bias = np.asarray(gyro_bias_deg_h, float) / (1.0 if scale is None else np.asarray(scale, float))
    return np.linalg.lstsq(true_axes[use], bias[use], rcond=None)[0]


@dataclass(frozen=True)
class LoadedGyroCalibration:
    """The gyro calibration an FSW was loaded with ([fsw_params], icd/flight_params.py), read the way
    the ICD defines those parameters: input axes tilted by du, dv, symmetric and asymmetric scale
    factors. Nominal axes and no scale factors where the profile loads none."""
    axes: np.ndarray          # (4, 3)
    sf: np.ndarray            # (4,)
    asf: np.ndarray           # (4,)

    @classmethod
    def from_fsw_params(cls, params: dict) -> LoadedGyroCalibration:
        mis = np.asarray(params.get("gyro_misalignment_arcsec", np.zeros(8)), float).reshape(4, 2)
        return cls(misaligned_axes(mis), np.asarray(params.get("gyro_scale_factor_ppm", np.zeros(4)), float) * 1e-6,
                   np.asarray(params.get("gyro_asym_scale_factor_ppm", np.zeros(4)), float) * 1e-6)


def true_gyro_axes(profile: Profile) -> np.ndarray:
    return misaligned_axes(profile.gyros.misalignment_arcsec)


def relative_misalignment_arcsec(ast1_arcsec, ast2_arcsec) -> np.ndarray:
    """AST2-vs-AST1 misalignment in AST2 axes (what q_err = conj(q_ast1) q_ast2 measures, Eq 2):
    each tracker reports q_BI A_k with A_k = N_k exp(m_k) N_k^-1 (N nominal, m in tracker axes),
    so q_err = A_1^-1 A_2, expressed in AST2 axes: N_2^-1 q_err N_2."""
    a = {}
    for name, m in (("ast1", ast1_arcsec), ("ast2", ast2_arcsec)):
        n = TRACKER_ALIGNMENTS[name]
        a[name] = n * Rotation.from_rotvec(np.asarray(m, float) * ARCSEC) * n.inv()
    n2 = TRACKER_ALIGNMENTS["ast2"]
    return (n2.inv() * a["ast1"].inv() * a["ast2"] * n2).as_rotvec() / ARCSEC
