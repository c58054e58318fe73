"""The registry of flight parameters: the names a profile's [fsw_params] may give, as the FSW
receives them (HIL_FSW_PARAMS, a JSON object; docs/ICD.md), with unit, length and meaning;
docs/FLIGHT_PARAMS.md is this table (`python -m icd.flight_params` writes it).

The bench's builds read these; a profile naming anything else is refused when it loads, so that a
misspelling cannot pass silently. Parameters of your own FSW start with "x_" and pass unchecked.
"""
from __future__ import annotations

import difflib
import sys
from dataclasses import dataclass

USER_PREFIX = "x_"


@dataclass(frozen=True)
class FlightParam:
    unit: str
    doc: str
    length: int = 1          # >1: a list of exactly that many numbers
    used_by: str = "all"     # all | build47 | build49 | ours | attitude (build47, build49, ours)


def _fit(unit: str, doc: str) -> FlightParam:
    return FlightParam(unit, f"clock fit: {doc}", used_by="ours")


FLIGHT_PARAMS: dict[str, FlightParam] = {
    "link_silence_s": FlightParam("s", "the FSW gives up after a link silent this long (default 30)"),
    "imu_latency_s": FlightParam("s", "IMU sampling-to-put latency the time tags remove", used_by="build49, ours"),
    "dt_tolerance_s": FlightParam("s", "Build 4.7's tolerance on the MET interval between pulls", used_by="build47"),
    "min_clean_run_s": FlightParam("s", "Build 4.9: burst-free seconds before the drift period is trusted",
                                   used_by="build49"),
    # the attitude task's ground calibration and tuning (fsw_under_test/attitude/params.py)
    "gyro_misalignment_arcsec": FlightParam("arcsec", "gyro du, dv per gyro A-D", 8, "attitude"),
    "gyro_scale_factor_ppm": FlightParam("ppm", "symmetric scale factor per gyro A-D", 4, "attitude"),
    "gyro_asym_scale_factor_ppm": FlightParam("ppm", "asymmetric scale factor per gyro A-D", 4, "attitude"),
    "trk_cov_scale_rad2": FlightParam("rad^2", "tracker variance per raw covariance count, per axis", 3, "attitude"),
    "trk_cov_bias_rad2": FlightParam("rad^2", "tracker variance added per axis (the Fig 15 fix)", 3, "attitude"),
    "trk_latency_s": FlightParam("s", "tracker time-tag latency correction (0: uncorrected)", used_by="attitude"),
    "ast2_alignment_arcsec": FlightParam("arcsec", "ground-calibrated AST2 misalignment, AST2 axes", 3, "attitude"),
    "att_arw_deg_rt_h": FlightParam("deg/sqrt(h)", "gyro angle random walk of the filter model", used_by="attitude"),
    "att_brw_deg_h_rt_h": FlightParam("deg/h/sqrt(h)", "gyro bias random walk of the filter model", used_by="attitude"),
    "att_process_noise_factor": FlightParam("", "process noise multiplier (Build 4.9: 1)", used_by="attitude"),
    "build47_process_noise_factor": FlightParam("", "Build 4.7's process noise formulation error (default 10)",
                                                used_by="build47"),
    "att_chi2_threshold": FlightParam("", "tracker measurement gate, chi-square with 3 dof", used_by="attitude"),
    "att_reset_after_s": FlightParam("s", "filter reset after this long without an accepted measurement",
                                     used_by="attitude"),
    "att_sigma0_arcsec": FlightParam("arcsec", "initial attitude 1-sigma", used_by="attitude"),
    "att_bias_sigma0_deg_h": FlightParam("deg/h", "initial gyro bias 1-sigma", used_by="attitude"),
    "att_converged_bias_sigma_deg_h": FlightParam("deg/h", "bias 1-sigma below which the filter is converged",
                                                  used_by="attitude"),
    "att_min_imu_intervals": FlightParam("", "IMU intervals a second needs, else tracker-only mode",
                                         used_by="attitude"),
    "att_misalignment_tau_s": FlightParam("s", "time constant of the AST2 misalignment states", used_by="attitude"),
    # the 50 Hz control task of every build (fsw_under_test/control/params.py)
    "ctrl_ea_spin_deg_s": FlightParam("deg/s", "EA spin command about +Y (default one revolution per 3.5 h)"),
    "ctrl_ea_bandwidth_rad_s": FlightParam("rad/s", "EA controller natural frequency (default 0.2)"),
    "ctrl_hold_bandwidth_rad_s": FlightParam("rad/s", "inertial-hold controller natural frequency (default 0.1)"),
    "ctrl_tcm_accel_m_s2": FlightParam("m/s^2", "nominal TCM acceleration, until the burn measures its own"),
    # ours: the window-bracket clock fit (fsw_under_test/clock_fit.py FitConfig)
    "latency_s": _fit("s", "IMU latency (imu_latency_s sets it too)"),
    "met_resolution_s": _fit("s", "pull MET quantisation"),
    "window_s": _fit("s", "window at least this (else 5 drift periods, up to 6,000 s)"),
    "capacity": _fit("", "ring buffer of binding constraints"),
    "margin_s": _fit("s", "keep a constraint this close"),
    "margin_cap_s": _fit("s", "cap on the 4-sigma margin"),
    "rate_sigma_ppm": _fit("ppm", "prior on the rate error"),
    "drift_sigma_ppm_per_h": _fit("ppm/h", "prior on the rate drift"),
    "delay_prior_mean_s": _fit("s", "prior mean of the put delay"),
    "delay_prior_count": _fit("", "weight of the put-delay prior, in pseudo-observations"),
    "delay_min_s": _fit("s", "smallest put delay"),
    "delay_max_s": _fit("s", "largest put delay"),
    "newton_iterations": _fit("", "Newton iterations per fit"),
    "delay_iterations": _fit("", "put-delay iterations per fit"),
}


def check(params: dict) -> None:
    """Raise ValueError naming the first parameter that is unknown or has the wrong length."""
    for name, value in params.items():
        if name.startswith(USER_PREFIX):
            continue
        known = FLIGHT_PARAMS.get(name)
        if known is None:
            close = difflib.get_close_matches(name, FLIGHT_PARAMS, n=1)
            hint = f"did you mean '{close[0]}'?" if close else "docs/FLIGHT_PARAMS.md lists them"
            raise ValueError(f"'{name}': no such flight parameter ({hint}; your own FSW's start with '{USER_PREFIX}')")
        length = len(value) if isinstance(value, list) else 1
        if length != known.length:
            raise ValueError(f"'{name}': {known.length} value(s) expected, got {length}")


def markdown() -> str:
    rows = [f"| `{name}` | {p.unit or '-'} | {p.length} | {p.used_by} | {p.doc} |" for name, p in FLIGHT_PARAMS.items()]
    return "\n".join(["# Flight parameters ([fsw_params])", "",
                      "Written by `python -m icd.flight_params > docs/FLIGHT_PARAMS.md` from `icd/flight_params.py`.",
                      f"A profile naming any other parameter is refused, except names starting with `{USER_PREFIX}`",
                      "(your own FSW's, passed through unchecked).", "",
                      "| Parameter | Unit | Values | Read by | Meaning |", "|---|---|---|---|---|", *rows, ""])


if __name__ == "__main__":
    sys.stdout.write(markdown())
