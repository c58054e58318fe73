"""Stale/skip bursts emerge from the clocks (paper Figs 4, 7, 8; READING-NOTES numbers)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from harness.profile import BusSection, ImuClockSection, Profile, RunSection, TrackersSection, TrackerSection
from harness.scenario import Scenario

NO_TRACKERS = TrackersSection(ast1=TrackerSection(enabled=False), ast2=TrackerSection(enabled=False))


def profile(clock: dict | None = None, bus: dict | None = None) -> Profile:
    return Profile(run=RunSection(name="bursts", duration_s=1.0), trackers=NO_TRACKERS,
                   imu_clock=ImuClockSection(**(clock or {})), bus=BusSection(**(bus or {})))


@dataclass
class Series:
    second: np.ndarray        # per pull
    k: np.ndarray
    met: np.ndarray
    stale: np.ndarray
    skipped: np.ndarray
    put_phase: np.ndarray     # per pull: nominal put (sample + latency) of the message read, minus its second
    counts: dict[int, int]    # messages per second

    def events(self, second: int) -> tuple[list[int], list[int], list[int]]:
        m = self.second == second
        skip = m & (self.skipped > 0)
        return list(self.k[m & self.stale]), list(self.k[skip]), list(self.skipped[skip])

    def is_fig8(self, second: int) -> bool:
        """One skip at pull 1 immediately followed by one stale at pull 2, 98 clean windows."""
        return self.events(second) == ([2], [1], [1])


def run(p: Profile, seconds: int, seed: int = 1) -> Series:
    cols = {name: [] for name in ("second", "k", "met", "stale", "skipped", "put_phase")}
    counts = {}
    latency = p.imu_clock.latency_s
    for frame in Scenario(p, seed).major_frames(seconds):
        t = frame.truth
        nominal_put = dict(zip(t.msg_index.tolist(), (t.msg_sample_met + latency).tolist()))
        cols["second"].append(np.full(100, t.second))
        cols["k"].append(np.arange(1, 101))
        cols["met"].append(t.pull_met)
        cols["stale"].append(t.pull_stale)
        cols["skipped"].append(t.pull_skipped)
        cols["put_phase"].append(np.array([nominal_put.get(i, np.nan) for i in t.pull_index.tolist()]) - t.second)
        counts[t.second] = t.messages_in_second
    return Series(**{n: np.concatenate(v) for n, v in cols.items()}, counts=counts)


@dataclass
class Burst:
    start: int         # first second with a stale or skip
    end: int
    first_off: int     # first second whose message count is not 100
    tail_start: int    # longest run of Fig 8 seconds
    tail: int


def bursts(s: Series, gap: int = 60) -> list[Burst]:
    sec = np.unique(s.second[s.stale | (s.skipped > 0)])
    out = []
    for g in np.split(sec, np.flatnonzero(np.diff(sec) > gap) + 1):
        if not len(g):
            continue
        span = range(int(g[0]), int(g[-1]) + 1)
        best, run_len, best_start = 0, 0, int(g[0])
        for n in span:
            run_len = run_len + 1 if s.is_fig8(n) else 0
            if run_len > best:
                best, best_start = run_len, n - run_len + 1
        first_off = next(n for n in span if s.counts[n] != 100)
        out.append(Burst(int(g[0]), int(g[-1]), first_off, best_start, best))
    return out


@pytest.fixture(scope="module")
def slow() -> tuple[Series, list[Burst]]:
    s = run(profile(), 2300)
    return s, bursts(s)


def test_spacing_is_200_s(slow):
    s, b = slow
    assert len(b) >= 10
    # the bursts are "complete" only away from the run's edges
    starts = np.array([x.first_off for x in b])
    spacing = np.diff(starts)
    assert np.all(np.abs(spacing - 200) <= 20), spacing        # 0.01 s / 50 ppm = 200 s, +/-10 %
    assert abs(np.mean(spacing) - 200) < 4


def test_message_counts_and_first_off_second_is_99(slow):
    s, b = slow
    assert set(s.counts.values()) <= {99, 100, 101}
    assert all(s.counts[x.first_off] == 99 for x in b)


def test_phase_durations(slow):
    """Measured (default profile, seed 1): noisy phase ~10-20 s (median ~14), Fig 8 tail median ~13 s."""
    _, b = slow
    noisy = np.array([x.tail_start - x.start for x in b])
    tail = np.array([x.tail for x in b])
    assert 10 <= np.median(noisy) <= 18 and noisy.min() >= 5, noisy
    assert 11 <= np.median(tail) <= 16 and tail.min() >= 5 and tail.max() <= 18, tail


def test_tail_is_fig8_and_caused_by_the_late_first_pull(slow):
    s, b = slow
    delay = profile().bus.first_pull_delay_s
    for x in b:
        assert x.tail_start > x.first_off        # slow clock: the tail follows the crossing
        for n in range(x.tail_start, x.tail_start + x.tail):
            m = s.second == n
            # exactly one skip (of one message) at pull 1, one stale at pull 2, nothing in the 98 others
            assert list(np.flatnonzero(s.skipped[m])) == [0] and list(np.flatnonzero(s.stale[m])) == [1]
            assert s.counts[n] == 100
    # every Fig 8 second of the run: two messages were put in window 1, the second of them (the one
    # read) nominally after MET n.01 but before the late pull k = 1 at MET n.0108
    fig8 = [n for n in np.unique(s.second) if s.is_fig8(n)]
    assert len(fig8) >= 10 * len(b)
    phase = np.array([s.put_phase[(s.second == n) & (s.k == 1)][0] - 0.01 for n in fig8])
    assert np.all((phase > -1e-4) & (phase < delay + 1e-4)), phase


def test_fast_clock_puts_101_first_and_tail_before_crossing():
    s = run(profile({"rate_error_ppm": 50.0, "initial_phase_s": 0.004}), 1300)
    b = [x for x in bursts(s) if x.end < 1300 + 10_000 - 5]
    assert len(b) >= 5
    for x in b:
        assert s.counts[x.first_off] == 101
        assert x.tail >= 5 and x.tail_start + x.tail <= x.first_off + 2


@pytest.mark.parametrize("rate, kind", [(-50.0, "stale"), (50.0, "skip")])
def test_without_jitter_each_burst_is_one_event(rate, kind):
    s = run(profile({"rate_error_ppm": rate, "wander_ppm": 0.0, "put_jitter_s": 0.0},
                    {"pull_jitter_s": 0.0, "first_pull_delay_s": 0.0}), 1100)
    stale, skip = np.flatnonzero(s.stale), np.flatnonzero(s.skipped > 0)
    events = stale if kind == "stale" else skip
    assert len(stale if kind == "skip" else skip) == 0
    assert np.all(s.skipped[skip] == 1)
    assert len(events) >= 5
    spacing = np.diff(s.met[events])
    assert np.all(np.abs(spacing - 200.0) < 0.02), spacing     # exactly 0.01 s / 50 ppm


def test_drift_period_follows_the_wander_closed_form():
    """Events happen each time the accumulated lag t - tau(t) grows by 0.01 s (period 0.01/|r(t)|)."""
    r, a, period, phase = -50.0, 15.0, 2000.0, 30.0
    clock = {"rate_error_ppm": r, "wander_ppm": a, "wander_period_s": period, "wander_phase_deg": phase,
             "put_jitter_s": 0.0}
    s = run(profile(clock, {"pull_jitter_s": 0.0, "first_pull_delay_s": 0.0}), 2100)
    t = s.met[np.flatnonzero(s.stale)]
    assert len(t) >= 9 and not np.any(s.skipped)
    t0 = 10_000 + ImuClockSection().initial_phase_s
    w = 2 * np.pi / period
    # lag(t) = t - tau(t), written out from the rate 1 + r + a sin(w (t - t0) + phase)
    lag = -1e-6 * (r * (t - t0) + a / w * (np.cos(np.radians(phase)) - np.cos(w * (t - t0) + np.radians(phase))))
    assert np.all(np.abs(np.diff(lag) - 0.01) < 0.01 * 0.02), np.diff(lag)
    spacing = np.diff(t)
    assert spacing.max() - spacing.min() > 40       # the wander visibly moves the period
