"""The 1 Hz attitude estimation task of Build 4.9 (AAS 06-086, "Additional Software Changes").

Each second: propagate the MEKF over the last second's IMU samples at their (corrected) time tags,
update it with each tracker measurement at its latency-corrected epoch after a chi-square gate.
Reset: when 50 s pass without an accepted tracker measurement (all rejected, or none valid), the
first valid measurement after that resets the covariance (bias estimate kept) and is forced in.
Forced measurements (initialisation, reset, return from tracker-only mode) must report a positive
definite covariance: one with a zero term (the quantised cross-boresight variance reading 0) would
collapse the large covariance onto a wrong bias and lock the gate out, so it is refused (counted
as rejected, the filter not started or updated) and the next measurement with a usable covariance
is taken instead. The same holds until the filter has converged (bias sigma under
converged_bias_sigma_deg_h on every axis, e.g. during the first seconds after a start or reset):
only then is such a measurement gated like any other, and the chi-square test rejects it because
the filter's own attitude covariance is small (the paper's Fig 15 toggling 6/7). When the gyro
data are lost (fewer than min_imu_intervals good intervals) the filter is not run: tracker-only
mode takes the attitude from the latest valid tracker and the rate from its quaternion sequence;
when the gyros come back the filter restarts from that attitude (bias kept, next measurement forced).
The estimate is published at the end of the major frame (MET second + 1), predicted there from
the filter state, which itself stays at the last IMU sample (see _published).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from fsw_under_test.attitude import quat
from fsw_under_test.attitude.mat3 import Mat
from fsw_under_test.attitude.mekf import DEG_H, Mekf
from fsw_under_test.attitude.misalignment import MisalignmentFilter
from fsw_under_test.attitude.output import (IMU_GOOD, NAN3, TRACKER_USED, TRACKER_VALID, AttitudeSecond,
                                            Status, canonical)
from fsw_under_test.attitude.params import EstimatorParams
from fsw_under_test.attitude.timeline import ImuSamples, Intervals, Timeline, build_intervals
from fsw_under_test.attitude.tracker_meas import ARCSEC, Measurements, decode_trackers
from fsw_under_test.attitude.tracker_only import Coast, tracker_only

RESET_TOLERANCE_S = 1e-6   # time-tag arithmetic: a measurement exactly reset_after_s later does not reset


class AttitudeEstimator:
    def __init__(self, params: EstimatorParams | None = None) -> None:
        self.p = params or EstimatorParams()
        self.noise = self.p.noise
        self.filter: Mekf | None = None
        self.misalignment = MisalignmentFilter(self.p.misalignment_time_constant_s)
        self.coast: Coast | None = None          # set while in tracker-only mode
        self._carry = ImuSamples.empty()         # the previous second's last usable sample
        self._force = False                      # next measurement goes in without the gate
        self._last_accepted: float | None = None  # epoch of the latest accepted measurement
        self._mask: np.ndarray | None = None     # gyro set in use
        self._history = Measurements.empty()
        self.bias_estimation = True              # ground command: off zeroes the bias and holds it

    def set_bias_estimation(self, on: bool) -> None:
        self.bias_estimation = on
        self._hold_bias()

    def _hold_bias(self) -> None:
        """Bias estimation off: the estimate is zero and its covariance block too, so no update moves it."""
        f = self.filter
        if self.bias_estimation or f is None:
            return
        p = f.P.copy()
        p[3:, :] = 0.0
        p[:, 3:] = 0.0
        f.P, f.bias = p, (0.0, 0.0, 0.0)

    def load_params(self, params: EstimatorParams) -> None:
        """A flight-parameter load (commandable in flight): the filter state is kept."""
        self.p, self.noise = params, params.noise
        self.misalignment.time_constant_s = params.misalignment_time_constant_s
        if self.filter is not None:
            self.filter.noise = self.noise

    # --- the 1 Hz step --------------------------------------------------------------------
    def step(self, second: int, imu: ImuSamples, names: Sequence[str], trackers: np.ndarray) -> AttitudeSecond:
        """One second: its IMU samples and its TrackerMessage records (icd.bulk), names[i] sent trackers[i]."""
        valid = decode_trackers(names, trackers, self.p.tracker)
        self.misalignment.update(valid)
        samples = self._carry.then(self._usable(imu))
        intervals = self._intervals(samples, valid)
        end = second + 1.0
        if self._imu_good(intervals):
            out = self._filter_second(second, end, Timeline(intervals), valid)
            self._carry = samples.take(slice(-1, None))
        else:
            out = self._tracker_only_second(second, end, valid)
            self._carry = ImuSamples.empty()     # no interval may span the outage
        self._history = valid
        return out

    # --- hooks the Build 4.7 variant overrides -------------------------------------------------
    def _usable(self, imu: ImuSamples) -> ImuSamples:
        """Rejected samples are skipped: the accumulated angles have no gaps, so the next good
        sample's interval covers them."""
        return imu.take(~imu.rejected) if imu.rejected.any() else imu

    def _intervals(self, samples: ImuSamples, valid: Measurements) -> Intervals:
        return build_intervals(samples, self.p.calibration)

    def _imu_good(self, intervals: Intervals) -> bool:
        return int(intervals.good.sum()) >= self.p.min_imu_intervals

    # --- filter mode -------------------------------------------------------------------------
    def _filter_second(self, second: int, end: float, tl: Timeline, valid: Measurements) -> AttitudeSecond:
        if self.coast is not None:
            self._restart(self.coast.q, self.coast.met)
        self._check_gyro_set(tl)
        nu, chi2, used, accepted, rejected, reset = NAN3, np.nan, False, 0, 0, False
        epochs, informative, r_rows = valid.epoch.tolist(), valid.informative.tolist(), valid.r.reshape(-1, 9).tolist()
        for i, q in enumerate(valid.q.tolist()):
            if self.filter is None and not informative[i]:
                rejected += 1                    # cannot initialise the filter: wait for the next
                continue
            if self.filter is None:
                self._start(tuple(q), epochs[i])
            self._propagate(tl, epochs[i])
            used, nu, chi2, did_reset = self._measure(epochs[i], q, r_rows[i], informative[i])
            accepted, rejected, reset = accepted + used, rejected + (not used), reset or did_reset
        if self.filter is not None:      # commit only up to the last sample: see _published
            self._propagate(tl, min(end, tl.end[-1]))
        status = Status(IMU_GOOD | (TRACKER_VALID if len(valid) else 0) | (TRACKER_USED if len(valid) and used else 0))
        return self._publish(second, end, tl, status, np.asarray(nu), chi2, accepted, rejected, reset)

    def _start(self, q: quat.Quat, epoch: float) -> None:
        self.filter = Mekf(q, (0.0, 0.0, 0.0), self._p0(), epoch, self.noise)
        self._force = True

    def _p0(self) -> np.ndarray:
        return np.diag([(self.p.att_sigma0_arcsec * ARCSEC) ** 2] * 3 + [(self.p.bias_sigma0_deg_h * DEG_H) ** 2] * 3)

    def _restart(self, q: quat.Quat, met: float) -> None:
        """Back from tracker-only mode: attitude from the tracker, bias kept (its covariance grown
        by the bias random walk over the outage), next measurement forced in."""
        f, self.coast = self.filter, None
        if f is None:
            return
        p = self._p0()
        p[3:, 3:] = f.P[3:, 3:] + self.noise.factor * self.noise.brw ** 2 * max(met - f.met, 0.0) * np.eye(3)
        f.P, f.q, f.met, self._force = p, q, met, True

    def _check_gyro_set(self, tl: Timeline) -> None:
        """A new gyro set changes what body bias the gyros show (the parity part of the 4 gyro
        biases): let the bias re-converge."""
        mask = tl.last_mask
        if self.filter is not None and self._mask is not None and not np.array_equal(mask, self._mask):
            p = self.filter.P.copy()
            p[3:, 3:] += (self.p.bias_sigma0_deg_h * DEG_H) ** 2 * np.eye(3)
            self.filter.P = p
        self._mask = mask

    def _propagate(self, tl: Timeline, t: float, f: Mekf | None = None) -> None:
        f = f or self.filter
        if t > f.met:
            f.propagate(*tl.slice(f.met, t))
            f.met = t

    def _measure(self, epoch: float, q: quat.Quat, r: Mat, informative: bool) -> tuple[bool, tuple, float, bool]:
        """Reset check, gate and update; (used, innovation, chi-square, reset); q and r (the
        measurement covariance, row-major 9 floats) as any sequences of floats."""
        f = self.filter
        reset = self._reset_due(epoch)
        if reset:
            f.P, self._force = self._p0(), True  # bias estimate kept
        self._hold_bias()
        inn = f.innovation(q, r)
        if not informative and (self._force or not self._converged()):
            return False, inn.nu, inn.chi2, reset    # refused: a zero variance must not be forced in
        if self._force or inn.chi2 <= self.p.chi2_threshold:
            f.update(inn)
            self._hold_bias()
            self._force, self._last_accepted = False, epoch
            return True, inn.nu, inn.chi2, reset
        return False, inn.nu, inn.chi2, reset

    def _converged(self) -> bool:
        """Bias sigma below its flight-parameter limit on every axis: only then may a measurement
        with a zero variance term go through the gate (its update collapses the attitude
        covariance on that axis and moves the bias by up to ~5 bias sigmas)."""
        limit = self.p.converged_bias_sigma_deg_h * DEG_H
        return all(v < limit ** 2 for v in self.filter.cov.diagonal()[3:])

    def _reset_due(self, epoch: float) -> bool:
        """More than reset_after_s since the latest accepted measurement (none pending forced)."""
        if self._force or self._last_accepted is None:
            return False
        return epoch - self._last_accepted > self.p.reset_after_s + RESET_TOLERANCE_S

    def _published(self, tl: Timeline, end: float) -> Mekf:
        """A copy of the filter predicted from its last sample to the end of the frame. The filter
        itself stays at the last sample: committing the extrapolation would lock one interval's
        gyro quantisation and noise, scaled up, into the attitude every second (a random walk
        several times the gyro's own ARW), since the next second starts from the frame boundary."""
        copy = self.filter.copy()
        self._propagate(tl, end, copy)
        return copy

    # --- tracker-only mode ---------------------------------------------------------------------
    def _tracker_only_second(self, second: int, end: float, valid: Measurements) -> AttitudeSecond:
        self.coast = tracker_only(valid, self._history, self.coast, end)
        status = Status.TRACKER_ONLY if len(valid) else Status.NO_DATA
        return self._publish(second, end, None, status, NAN3, np.nan, 1 if len(valid) else 0, 0, False)

    # --- output --------------------------------------------------------------------------------
    def _publish(self, second, end, tl, status, nu, chi2, accepted, rejected, reset) -> AttitudeSecond:
        f = self._published(tl, end) if tl is not None and self.filter is not None else self.filter
        bias = f.bias if f is not None else NAN3
        cov = np.array(f.cov.diagonal()) if f is not None else np.full(6, np.nan)
        if self.coast is not None:
            q, rate = self.coast.q, self.coast.rate
            cov[:3] = self.coast.att_var
        elif f is not None:                      # the published copy, at the end of the frame
            q, rate = f.q, np.array([r - b for r, b in zip(tl.last_rate, bias)])
        else:
            q, rate = None, NAN3
        q = canonical(np.array(q)) if q is not None else np.full(4, np.nan)
        return AttitudeSecond(second, end, q, rate, np.array(bias) / DEG_H, cov, nu, float(chi2), status,
                              int(accepted), int(rejected), reset, self.misalignment.ast2_arcsec)
