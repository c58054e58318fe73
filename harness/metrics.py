"""The registry of summary.json metrics: every name the scoring writes, with its unit and meaning.

A profile's criteria are checked against it when the profile loads (a misspelled metric is a bad
profile, not a failed run), reports print the units, and docs/METRICS.md is this table
(`python -m harness.metrics` writes it; a test keeps the two equal).
"""
from __future__ import annotations

import sys
from dataclasses import dataclass


@dataclass(frozen=True)
class Metric:
    unit: str          # "" for counts, ratios and flags
    doc: str
    scalar: bool = True   # False: a histogram (dict), not usable in a criterion


def _axes(name: str, unit: str, doc: str) -> dict[str, Metric]:
    """name_x, name_y, name_z (body axes)."""
    return {f"{name}_{axis}": Metric(unit, f"{doc}, body {axis.upper()}") for axis in "xyz"}


def _consistency(prefix: str, what: str, dof: int) -> dict[str, Metric]:
    """The chi-square consistency family of one normalised error (harness.scoring.consistency)."""
    return {
        f"{prefix}_mean": Metric("", f"mean {what} ({dof} dof: 'consistent' is about {dof})"),
        f"{prefix}_samples": Metric("", f"{what} samples scored"),
        f"{prefix}_bound_low": Metric("", f"lower 95 % bound of the mean {what}, samples independent"),
        f"{prefix}_bound_high": Metric("", f"upper 95 % bound of the mean {what}, samples independent"),
        f"{prefix}_mean_in_bounds": Metric("", "1 if the mean is inside the per-sample bounds (diagnostic)"),
        f"{prefix}_effective_samples": Metric("", f"{what} samples after the autocorrelation correction"),
        f"{prefix}_effective_bound_low": Metric("", "lower 95 % bound for the effective sample count"),
        f"{prefix}_effective_bound_high": Metric("", "upper 95 % bound for the effective sample count"),
        f"{prefix}_mean_in_effective_bounds": Metric("", "1 if the mean is inside the effective-sample bounds"),
    }


METRICS: dict[str, Metric] = {
    # scoring window
    "warmup_s": Metric("s", "IMU metrics scored after this much MET"),
    "scored_from_met": Metric("s", "MET the IMU metrics start at"),
    "attitude_warmup_s": Metric("s", "attitude metrics scored after this much MET"),
    "attitude_scored_from_met": Metric("s", "MET the attitude metrics start at"),
    # time tags and rates (the paper's Tables 1 and 2, Figs 4-8)
    "time_tag_error_rms_ms": Metric("ms", "RMS of FSW time tag minus the true sampling MET"),
    "time_tag_error_max_ms": Metric("ms", "largest |time tag error|"),
    "time_tag_samples": Metric("", "time-tagged samples scored"),
    "time_tag_valid_fraction": Metric("", "share of new-message samples whose tag the FSW flagged valid"),
    "time_tag_error_rms_all_ms": Metric("ms", "RMS time tag error of every new-message sample, flagged valid or not"),
    "rate_error_rms_deg_s": Metric("deg/s", "RMS body-rate error against truth"),
    "rate_error_max_deg_s": Metric("deg/s", "largest body-rate error (the rate spikes)"),
    "rate_noise_floor_deg_s": Metric("deg/s", "rate error a perfect corrector would still see (gyro noise)"),
    "rate_samples": Metric("", "rate samples scored"),
    "rate_spikes": Metric("", "rate samples whose error exceeds the spike threshold"),
    "rejected_samples": Metric("", "valid IMU samples the FSW rejected"),
    "samples_missing": Metric("", "pulls with no FSW_SAMPLE"),
    # stale and skipped messages
    "stale_truth": Metric("", "stale (repeated) messages the emulator produced"),
    "stale_detected": Metric("", "stale messages the FSW reported"),
    "stale_missed": Metric("", "stale messages the FSW did not detect"),
    "stale_miscount": Metric("", "|stale reported - stale truth|, per second summed"),
    "skipped_truth": Metric("", "skipped messages the emulator produced"),
    "skipped_detected": Metric("", "skipped messages the FSW reported"),
    "skipped_missed": Metric("", "skipped messages the FSW did not detect"),
    "skipped_miscount": Metric("", "|skipped reported - skipped truth|, per second summed"),
    "bursts": Metric("", "stale/skip bursts in the scored window"),
    "burst_spacing_s": Metric("s", "mean spacing of the bursts (the drift period, ~200 s at 50 ppm)"),
    "messages_per_second": Metric("", "histogram of new IMU messages per second (truth)", scalar=False),
    "messages_per_second_fsw": Metric("", "histogram of messages per second the FSW counted", scalar=False),
    "messages_per_second_min": Metric("", "fewest new messages in a second (truth)"),
    "messages_per_second_max": Metric("", "most new messages in a second (truth)"),
    "messages_per_second_mismatch": Metric("", "seconds whose FSW count differs from truth"),
    # clock drift estimate
    "drift_ppm_truth": Metric("ppm", "true IMU clock rate error at the end of the run"),
    "drift_ppm_final": Metric("ppm", "the FSW's last drift estimate"),
    "drift_ppm_error": Metric("ppm", "|final drift estimate - truth|"),
    # the bus
    "frames_corrupted": Metric("", "frames the FSW reported failing their check"),
    "frames_corrupted_injected": Metric("", "frames the harness corrupted"),
    "frames_corrupted_missed": Metric("", "corrupted frames the FSW accepted"),
    "frames_dropped_injected": Metric("", "frames the harness dropped"),
    "frames_duplicated_injected": Metric("", "frames the harness duplicated"),
    "frames_garbage_injected": Metric("", "garbage bursts the harness inserted (serial)"),
    "frames_lost": Metric("", "frames the FSW reported lost"),
    # the attitude filter
    "attitude_error_rms_arcsec": Metric("arcsec", "RMS attitude error (estimate vs truth)"),
    "attitude_error_max_arcsec": Metric("arcsec", "largest attitude error"),
    **_axes("attitude_error_rms_arcsec", "arcsec", "RMS attitude error"),
    **_axes("attitude_error_max_arcsec", "arcsec", "largest attitude error"),
    **_axes("attitude_sigma_final_arcsec", "arcsec", "the filter's last attitude 1-sigma"),
    "attitude_samples": Metric("", "attitude estimates scored"),
    "attitude_within_3sigma_fraction": Metric("", "fraction of estimates within the filter's 3-sigma"),
    "attitude_resets": Metric("", "filter resets"),
    "attitude_status_good_fraction": Metric("", "fraction of seconds with a good attitude status"),
    "attitude_status_seconds": Metric("", "histogram of seconds per attitude status", scalar=False),
    "attitude_status_toggles_6_7": Metric("", "changes between status 6 and 7"),
    "bias_error_max_deg_h": Metric("deg/h", "largest gyro bias estimate error"),
    **_axes("bias_error_max_deg_h", "deg/h", "largest gyro bias estimate error"),
    **_axes("bias_error_rms_deg_h", "deg/h", "RMS gyro bias estimate error"),
    **_axes("bias_error_final_deg_h", "deg/h", "gyro bias estimate error at the end"),
    **_axes("bias_sigma_final_deg_h", "deg/h", "the filter's last bias 1-sigma"),
    **_axes("bias_error_slope_deg_h_per_h", "deg/h/h", "trend of the bias error (least squares)"),
    "bias_error_slope_max_deg_h_per_h": Metric("deg/h/h", "largest |bias error trend| of the axes (Fig 2's growth)"),
    "bias_samples": Metric("", "bias estimates scored"),
    "bias_within_3sigma_fraction": Metric("", "fraction of bias estimates within the filter's 3-sigma"),
    "misalignment_error_max_arcsec": Metric("arcsec", "largest error of the estimated AST2 misalignment"),
    **_axes("misalignment_error_arcsec", "arcsec", "AST2 misalignment estimate error"),
    **_axes("misalignment_estimate_arcsec", "arcsec", "AST2 misalignment estimate"),
    **_consistency("nees", "NEES of attitude and bias", 6),
    **_consistency("nees_attitude", "NEES of attitude", 3),
    **_consistency("nis", "NIS of the tracker measurements", 3),
    "tracker_measurements_accepted": Metric("", "tracker measurements the filter took"),
    "tracker_measurements_rejected": Metric("", "tracker measurements the chi-square gate refused"),
    "tracker_acceptance_ratio": Metric("", "accepted / (accepted + rejected)"),
    "tracker_rejections_pct": Metric("%", "rejected share of the tracker measurements"),
    "tracker_only_entries": Metric("", "entries into tracker-only mode"),
    "tracker_only_exits": Metric("", "exits from tracker-only mode"),
    "tracker_only_seconds": Metric("s", "seconds in tracker-only mode"),
    # the closed loop (harness.scoring.control, .burn; closed-loop runs only): EA = the command
    # timeline's EA windows (not within 600 s of a return to EA), spin = true body rate about +Y
    "control_cycles": Metric("", "50 Hz control cycles scored (truth control rows after the warm-up)"),
    "wheel_commands_missing": Metric("", "scored control cycles no WHEEL_CMD answered"),
    "spin_rate_dip_max_deg_s": Metric("deg/s", "largest drop of the true spin rate below the EA spin command, "
                                      "EA cycles (Fig 9's transient; positive: slower than commanded)"),
    "spin_rate_trend_deg_s_per_h": Metric("deg/s/h", "least-squares slope of the true spin rate, EA cycles from "
                                          "the warm-up to the first bias-estimation-off command (Fig 3's decrease)"),
    "spin_rate_offset_mean_deg_s": Metric("deg/s", "mean true spin rate minus the command, same cycles (negative: "
                                          "slower than commanded on average; docs/FIGS_2_3.md)"),
    "bias_estimate_trend_deg_h_per_h": Metric("deg/h/h", "least-squares slope of the FSW's Y bias estimate "
                                              "(FSW_ATTITUDE), same window (Fig 2's growth)"),
    "spin_rate_after_command_mean_deg_s": Metric("deg/s", "mean true spin rate, EA cycles from 600 s after the "
                                                 "bias-estimation-off command to the end (Fig 3's recovery)"),
    "bias_estimate_after_command_deg_h": Metric("deg/h", "mean FSW Y bias estimate over the same window"),
    "pointing_error_max_deg": Metric("deg", "largest true angle between the Sun sensor boresight (-Y) and the Sun, "
                                     "EA cycles"),
    "wheel_momentum_max_nms": Metric("N m s", "largest |sum of the wheels' momenta| (body), any mode"),
    "tcm_dv_error_mm_s": Metric("mm/s", "true |dV| of the first TCM after the warm-up (command to 1 s after "
                                "the last open valve) - target (positive: over-burn)"),
    "tcm_burn_time_s": Metric("s", "burn time T: last - first cycle end with a valve open, plus one cycle"),
    "tcm_burn_time_error_ms": Metric("ms", "T - target / (true |dV| / T): burn time beyond what the burn's mean "
                                     "true acceleration needed for the target"),
    "tcm_dv_fsw_mm_s": Metric("mm/s", "FSW_CONTROL dv at the cut-off report - true |dV| at the end of the "
                              "cycle it cut off at (its cutoff_met): the FSW's dV measurement error"),
    # the FSW's loaded gyro calibration against the true errors (harness.scoring.notes)
    "gyro_calibration_gap_arcsec": Metric("arcsec", "largest |true - loaded| gyro misalignment du or dv"),
    "gyro_calibration_gap_ppm": Metric("ppm", "largest |true - loaded| gyro scale factor (symmetric or asymmetric)"),
    # the run itself
    "realtime_factor": Metric("", "simulated seconds per wall second"),
    "harness_cpu_ms_per_s": Metric("ms/s", "harness CPU per simulated second"),
    "fsw_cpu_ms_per_s": Metric("ms/s", "FSW process CPU per simulated second"),
    "fsw_peak_rss_mb": Metric("MB", "the FSW process's peak resident memory"),
    "fsw_latency_ms_p50": Metric("ms", "median SYNC-to-ACK latency (realtime clock)"),
    "fsw_latency_ms_p99": Metric("ms", "99th percentile SYNC-to-ACK latency (realtime clock)"),
    "pacing_jitter_ms": Metric("ms", "RMS lateness of the paced pulls (realtime clock)"),
    "pacing_lag_max_ms": Metric("ms", "latest paced pull (realtime clock)"),
}


def unit_of(name: str) -> str:
    return METRICS[name].unit if name in METRICS else ""


def markdown() -> str:
    rows = [f"| `{name}` | {m.unit or '-'} | {m.doc}{'' if m.scalar else ' (not for criteria)'} |"
            for name, m in METRICS.items()]
    return "\n".join(["# Metrics of summary.json", "",
                      "Written by `python -m harness.metrics > docs/METRICS.md` from",
                      "`harness/metrics.py`; a profile's `[[criteria]]` may name any scalar metric here.", "",
                      "| Metric | Unit | Meaning |", "|--------|------|---------|", *rows, ""])


if __name__ == "__main__":
    sys.stdout.write(markdown())
