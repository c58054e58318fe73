"""Flight parameters of the attitude estimation task, and their names in HIL_FSW_PARAMS."""
from __future__ import annotations

from dataclasses import dataclass, field

from fsw_under_test.attitude.gyro_rates import GyroCalibration
from fsw_under_test.attitude.mekf import GyroNoise
from fsw_under_test.attitude.tracker_meas import TrackerParams

# the innovation gate, "set very conservatively": chi-square of 3 dof exceeded with probability 1e-5
# (a flight parameter table holds the number: scipy.stats.chi2.ppf(1 - 1e-5, 3), tests/test_scoring.py)
CHI2_THRESHOLD = 25.90174974567149


@dataclass(frozen=True)
class EstimatorParams:
    arw_deg_rt_h: float = 0.0003          # gyro angle random walk (per gyro)
    brw_deg_h_rt_h: float = 0.0005        # gyro bias random walk (per gyro)
    process_noise_factor: float = 1.0     # Build 4.7: 10
    calibration: GyroCalibration = field(default_factory=GyroCalibration)
    tracker: TrackerParams = field(default_factory=TrackerParams)
    chi2_threshold: float = CHI2_THRESHOLD
    reset_after_s: float = 50.0           # consecutive rejections before a filter reset
    att_sigma0_arcsec: float = 3600.0     # attitude sigma at (re)initialisation
    bias_sigma0_deg_h: float = 1.0        # bias sigma at start, reset and gyro-set change
    converged_bias_sigma_deg_h: float = 0.05  # below it, zero-variance measurements may be gated
    min_imu_intervals: int = 50           # good gyro intervals per second, else tracker-only mode
    misalignment_time_constant_s: float = 1800.0

    @property
    def noise(self) -> GyroNoise:
        return GyroNoise.from_flight_units(self.arw_deg_rt_h, self.brw_deg_h_rt_h, self.process_noise_factor)

    @classmethod
    def from_flight_params(cls, p: dict) -> "EstimatorParams":
        """Keys (all optional): att_arw_deg_rt_h, att_brw_deg_h_rt_h, att_process_noise_factor,
        gyro_misalignment_arcsec (8), gyro_scale_factor_ppm (4), gyro_asym_scale_factor_ppm (4),
        trk_cov_scale_rad2 (3), trk_cov_bias_rad2 (3), trk_latency_s, ast2_alignment_arcsec (3),
        att_chi2_threshold, att_reset_after_s, att_sigma0_arcsec, att_bias_sigma0_deg_h, att_converged_bias_sigma_deg_h,
        att_min_imu_intervals, att_misalignment_tau_s."""
        d = cls()
        cal = GyroCalibration.from_flight_params(p.get("gyro_misalignment_arcsec"), p.get("gyro_scale_factor_ppm"),
                                                 p.get("gyro_asym_scale_factor_ppm"))
        trk = TrackerParams(tuple(p.get("trk_cov_scale_rad2", d.tracker.cov_scale)),
                            tuple(p.get("trk_cov_bias_rad2", d.tracker.cov_bias)),
                            float(p.get("trk_latency_s", d.tracker.latency_s)),
                            {"ast2": tuple(p["ast2_alignment_arcsec"])} if "ast2_alignment_arcsec" in p else {})
        return cls(float(p.get("att_arw_deg_rt_h", d.arw_deg_rt_h)),
                   float(p.get("att_brw_deg_h_rt_h", d.brw_deg_h_rt_h)),
                   float(p.get("att_process_noise_factor", d.process_noise_factor)), cal, trk,
                   float(p.get("att_chi2_threshold", d.chi2_threshold)),
                   float(p.get("att_reset_after_s", d.reset_after_s)),
                   float(p.get("att_sigma0_arcsec", d.att_sigma0_arcsec)),
                   float(p.get("att_bias_sigma0_deg_h", d.bias_sigma0_deg_h)),
                   float(p.get("att_converged_bias_sigma_deg_h", d.converged_bias_sigma_deg_h)),
                   int(p.get("att_min_imu_intervals", d.min_imu_intervals)),
                   float(p.get("att_misalignment_tau_s", d.misalignment_time_constant_s)))
