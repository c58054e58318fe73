"""The 1553 bus controller: 100 IMU pulls per major frame; a pull reads the latest put message.

Pull k of major frame n is at n + 0.01 k (+ Gaussian jitter), k = 1 late by first_pull_delay_s.
Stale and skipped messages are not modelled here: they follow from put and pull times.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PULLS_PER_FRAME = 100
MINOR_FRAME_S = 0.01


@dataclass
class Pulls:
    second: np.ndarray     # major frame of each pull
    k: np.ndarray          # 1..100 within the frame
    nominal: np.ndarray    # scheduled pull instant (no jitter): the slot other devices are synchronised to
    met: np.ndarray        # true pull instant
    met_read: np.ndarray   # MET as the flight computer reads it (quantised)


class BusController:
    def __init__(self, section, rng: np.random.Generator) -> None:
        self.section = section
        self.rng = rng
        self.next_second: int | None = None

    def pulls(self, first_second: int, seconds: int) -> Pulls:
        """Pulls of major frames first_second .. first_second + seconds - 1 (sequential calls)."""
        if self.next_second is not None and first_second != self.next_second:
            raise ValueError(f"bus frames are sequential: expected {self.next_second}, got {first_second}")
        s = self.section
        second = np.repeat(np.arange(first_second, first_second + seconds, dtype=np.int64), PULLS_PER_FRAME)
        k = np.tile(np.arange(1, PULLS_PER_FRAME + 1), seconds)
        nominal = second + (k * MINOR_FRAME_S + np.where(k == 1, s.first_pull_delay_s, 0.0))
        met = nominal + (self.rng.normal(0.0, s.pull_jitter_s, len(k)) if s.pull_jitter_s > 0 else 0.0)
        res = s.met_resolution_s
        met_read = np.round(met / res) * res if res > 0 else met.copy()
        self.next_second = first_second + seconds
        return Pulls(second, k, nominal, met, met_read)

    @staticmethod
    def read(pull_met: np.ndarray, put_met: np.ndarray, first_index: int = 0) -> np.ndarray:
        """Index of the latest message with put <= pull; put_met[0] is message first_index
        (first_index - 1 if nothing was put yet). Put times are increasing: jitter < 10 ms."""
        return np.searchsorted(put_met, pull_met, side="right") - 1 + first_index
