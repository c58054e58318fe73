"""Unwrapping the S-SIRU's 16-bit time tag and counters for a whole second of pulls at once.

Every step is taken modulo 2**16 and the wrap count is chosen from what is physically expected:
for the time tag the MET elapsed since the previous pull (no state: one vector operation), for
a counter its previous increment rate times this step's IMU clock count. That second rule chains
each new message to the one before it. A vector guess is checked against the rule for every row at
once: first the nearest congruent steps (right whenever each is within half a turn, less a count,
of its expected step, the usual case), then refined guesses (each pass makes at least one more
leading row exact). A guess that satisfies every row's rule is the sequential answer, since the
rule fixes each row from the previous one. Rows still unsettled after a few passes are done one
by one.
"""
from __future__ import annotations

import numpy as np

MODULUS = 1 << 16
VECTOR_PASSES = 4


def unwrap_step(raw_step: np.ndarray, expected: np.ndarray, modulus: int = MODULUS) -> np.ndarray:
    """The steps congruent to raw_step (mod modulus) nearest the expected steps."""
    return raw_step + modulus * np.rint((expected - raw_step) / modulus)


def counter_steps(raw: np.ndarray, tag_steps: np.ndarray, last_raw: np.ndarray,
                  last_rate: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unwrapped counter increments (n, c) of n new messages and the increment rate (per IMU
    count) of the last: raw counters (n, c), their time-tag steps (n,) in IMU counts, and the
    counters and increment rate before the first."""
    stacked = np.empty((len(raw) + 1, raw.shape[1]), np.int16)
    stacked[0], stacked[1:] = last_raw, raw                      # as int16 (wrapping)
    near = (stacked[1:] - stacked[:-1]).astype(np.int64)         # int16 wraps: the nearest congruent steps
    step = tag_steps[:, None]
    rate = near / step
    expected = np.empty_like(rate)
    expected[0] = last_rate
    expected[1:] = rate[:-1]
    expected *= step
    expected -= near
    if np.logical_and.reduce(np.abs(expected) < MODULUS / 2 - 1, axis=None):   # a count of margin: the rule picks near
        return near, rate[-1]
    raw_step = near % MODULUS

    def rule(d: np.ndarray) -> np.ndarray:
        return unwrap_step(raw_step, np.concatenate([last_rate[None], d[:-1] / step[:-1]]) * step)

    d = unwrap_step(raw_step, last_rate * step)                  # guess: the last rate held all second
    for _ in range(VECTOR_PASSES):
        refined = rule(d)
        if np.array_equal(refined, d):
            return d.astype(np.int64), d[-1] / step[-1]
        d = refined
    rate = last_rate
    for i in range(len(d)):                                      # the rest one by one
        d[i] = unwrap_step(raw_step[i], rate * step[i])
        rate = d[i] / step[i]
    return d.astype(np.int64), rate
