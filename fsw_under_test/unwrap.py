"""Unwrapping the S-SIRU's 16-bit time tag and counters for a whole second of pulls at once.

Every step is taken modulo 2**16 and the wrap count is chosen from what is physically expected:
for the time tag the MET elapsed since the previous pull (no state: one vector operation), for
a counter its previous increment rate times this step's IMU clock count. That second rule chains
each new message to the one before it. Slow counters (the usual case) provably take the nearest
congruent step in every row (_rule_holds); otherwise a vector guess is checked against the rule
for every row at once and refined (each pass makes at least one more leading row exact); a guess
that satisfies every row's rule is the sequential answer, since the rule fixes each row from the
previous one. Rows still unsettled after a few passes are done one by one.
"""
from __future__ import annotations

import numpy as np

MODULUS = 1 << 16
VECTOR_PASSES = 4


def unwrap_step(raw_step: np.ndarray, expected: np.ndarray, modulus: int = MODULUS) -> np.ndarray:
    """The steps congruent to raw_step (mod modulus) nearest the expected steps."""
    return raw_step + modulus * np.round((expected - raw_step) / modulus)


def counter_steps(raw: np.ndarray, tag_steps: np.ndarray, last_raw: np.ndarray, last_rate: np.ndarray) -> np.ndarray:
    """Unwrapped counter increments (n, c) of n new messages: raw counters (n, c), their time-tag
    steps (n,) in IMU counts, and the counters and increment rate (per count) before the first."""
    stacked = np.vstack([last_raw, raw])
    near = np.diff(stacked.astype(np.int16), axis=0).astype(np.int64)   # the nearest congruent steps
    if len(near) and _rule_holds(near, tag_steps, last_rate):
        return near
    raw_step = np.diff(stacked.astype(np.int64), axis=0) % MODULUS
    step = tag_steps[:, None]

    def rule(d: np.ndarray) -> np.ndarray:
        rate = np.vstack([last_rate, d[:-1] / step[:-1]])        # each row's previous increment rate
        return unwrap_step(raw_step, rate * step)

    d = unwrap_step(raw_step, last_rate * step)                  # guess: the last rate held all second
    for _ in range(VECTOR_PASSES):
        refined = rule(d)
        if np.array_equal(refined, d):
            return d.astype(np.int64)
        d = refined
    rate = last_rate
    for i in range(len(d)):                                      # the rest one by one
        d[i] = unwrap_step(raw_step[i], rate * step[i])
        rate = d[i] / step[i]
    return d.astype(np.int64)


def _rule_holds(near: np.ndarray, tag_steps: np.ndarray, last_rate: np.ndarray) -> bool:
    """Slow counters: if every nearest step d and every expected step (previous rate x step) are
    within a quarter turn (less a count), the rule's rounding picks d itself in every row."""
    if tag_steps.min() <= 0:
        return False
    limit = MODULUS / 4 - 1
    largest = max(-int(near.min()), int(near.max())) * (tag_steps.max() / tag_steps.min())
    return largest < limit and float(np.abs(last_rate).max()) * float(tag_steps[0]) < limit
