"""Timing metrics from the per-frame joins (harness.scoring.joins), after the warm-up:

  time_tag_error_rms_ms, time_tag_error_max_ms (max |error|), time_tag_samples,
  time_tag_valid_fraction (tags flagged valid / samples of new messages: a flag cannot hide errors);
  time_tag_error_rms_all_ms (every new message's tag, flagged valid or not: what a flag could hide);
  rate_error_rms_deg_s (RMS of the error-vector norm), rate_error_max_deg_s (max norm),
  rate_samples, rate_noise_floor_deg_s (median norm, at least one gyro count per 10 ms),
  rate_spikes (norms above 5x the floor).

The median comes from a log histogram (harness.scoring.stats.LogHistogram, 0.1 % bins); when it
is below one gyro count per 10 ms (every bench FSW so far), the floor is that quantum exactly and
the spikes are counted exactly too.
"""
from __future__ import annotations

import numpy as np

from harness.scoring.joins import FrameJoin
from harness.scoring.stats import LogHistogram, Moments
from icd.messages import GYRO_LSB_RAD

# One gyro count over one 10 ms message: below this a rate error is quantisation, not timing.
RATE_QUANTUM_DEG_S = float(np.degrees(GYRO_LSB_RAD / 0.01))
SPIKE_FACTOR = 5.0


def noise_floor(median: float | None) -> float:
    """Median error norm, but never below one gyro count per 10 ms (deg/s)."""
    return max(median or 0.0, RATE_QUANTUM_DEG_S)


class TimingScore:
    def __init__(self, t0: float) -> None:
        self.t0 = t0
        self.tags = Moments()
        self.every_tag = Moments()       # flagged valid or not
        self.new_samples = 0
        self.rates = Moments()
        self.norms = LogHistogram()
        self.quantum_spikes = 0          # norms above SPIKE_FACTOR x RATE_QUANTUM_DEG_S

    def add(self, j: FrameJoin) -> None:
        self.tags.add(j.tag_error[j.tag_met >= self.t0])
        scored_new = j.new_met >= self.t0
        self.new_samples += int(np.count_nonzero(scored_new))
        self.every_tag.add(j.new_error[scored_new])
        norm = np.linalg.norm(j.rate_error[j.rate_met >= self.t0], axis=1)
        self.rates.add(norm)
        self.norms.add(norm)
        self.quantum_spikes += int(np.sum(norm > SPIKE_FACTOR * RATE_QUANTUM_DEG_S))

    def floor(self) -> float:
        return noise_floor(self.norms.quantile(0.5))

    def metrics(self) -> dict:
        has_tags, has_rates = self.tags.n > 0, self.rates.n > 0
        floor = self.floor()
        spikes = self.quantum_spikes if floor == RATE_QUANTUM_DEG_S else self.norms.count_above(SPIKE_FACTOR * floor)
        return {
            "time_tag_samples": self.tags.n,
            "time_tag_error_rms_ms": float(self.tags.rms()[0]) * 1e3 if has_tags else None,
            "time_tag_error_max_ms": float(self.tags.max()[0]) * 1e3 if has_tags else None,
            "time_tag_valid_fraction": self.tags.n / self.new_samples if self.new_samples else None,
            "time_tag_error_rms_all_ms": float(self.every_tag.rms()[0]) * 1e3 if self.every_tag.n else None,
            "rate_samples": self.rates.n,
            "rate_error_rms_deg_s": float(self.rates.rms()[0]) if has_rates else None,
            "rate_error_max_deg_s": float(self.rates.max()[0]) if has_rates else None,
            "rate_noise_floor_deg_s": floor if has_rates else None,
            "rate_spikes": int(spikes) if has_rates else None,
        }
