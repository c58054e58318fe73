"""The FSW's per-second vector code against plain sequential references: the per-pull rules as
the flight software states them, one pull (or message) at a time, on random pull sequences with
time-tag and counter wraps, stale pulls, skipped messages, lost and duplicated pulls, cut into
seconds at random. Equality is exact: both sides do the same floating-point operations."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import fsw_under_test.unwrap as unwrap
from fsw_inputs import pull_records
from fsw_under_test.build47 import Build47
from fsw_under_test.clock_fit import MESSAGE_PERIOD_S, MINOR_FRAME_S, WindowBracketFit
from fsw_under_test.imu import ImuUnwrapper
from fsw_under_test.link import LinkBook
from icd.messages import ACCEL_LSB_M_S, GYRO_LSB_RAD, ImuMessage, ImuPull

M = 65536


def sequential_counters(raw, tag_steps, last_raw, last_rate):
    """The rule one message at a time: the step congruent to the raw step nearest the last
    increment rate times this step's IMU counts."""
    out, rate, prev = [], np.asarray(last_rate, float), np.asarray(last_raw, np.int64)
    for r, step in zip(np.asarray(raw, np.int64), tag_steps):
        raw_step = (r - prev) % M
        d = raw_step + M * np.round((rate * step - raw_step) / M)
        out.append(d)
        rate, prev = d / step, r
    return np.array(out).reshape(-1, len(last_rate)), rate


class SequentialUnwrapper:
    """The per-pull unwrapping rule (time tag from the MET elapsed, counters from the last rate)."""

    def __init__(self) -> None:
        self.last = None
        self.stale = self.skipped = 0

    def observe(self, met: float, tag: int, raw: np.ndarray):
        if self.last is None:
            self.count, self.counts, self.raw, self.rate = tag, raw.astype(float), raw, np.zeros(8)
            self.last = (met, tag)
            return True, 0, self.count, self.counts.copy()
        expected = (met - self.last[0]) * 250_000
        raw_step = (tag - self.last[1]) % M
        step = raw_step + M * round((expected - raw_step) / M)
        new = step != 0
        lost = max(round((met - self.last[0]) / 0.01) - 1, 0)
        skipped = max(round(step / 2500) - 1 - lost, 0) if new else 0
        if new:
            (d,), self.rate = sequential_counters([raw], [step], self.raw, self.rate)
            self.count, self.counts, self.raw = self.count + step, self.counts + d, raw
        self.stale += not new
        self.skipped += skipped
        self.last = (met, tag)
        return new, skipped, self.count, self.counts.copy()


def random_pulls(rng: np.random.Generator, n: int, fast: bool) -> list[ImuPull]:
    """Pulls every 10 ms (jittered) reading messages 0, 1 or 2-3 ahead; some lost on the link;
    counters integrating random rates (fast: most of a counter wrap per message)."""
    scale = 30_000 if fast else 800
    rates = np.cumsum(rng.normal(0, scale / 20, (n * 3 + 10, 8)), axis=0) + rng.uniform(-scale, scale, 8)
    counters = np.cumsum(np.rint(rates), axis=0).astype(np.int64) + rng.integers(0, M, 8)
    tag0, message, pulls = int(rng.integers(0, M)), 0, []
    for k in range(n):
        message += int(rng.choice([0, 1, 1, 1, 1, 1, 2, 3]))
        if rng.random() < 0.05:
            continue                                       # lost on the link
        imu = ImuMessage(seq=message % 256, status=0xFF, mode=0x02, time_tag=(tag0 + 2500 * message) % M,
                         gyro=tuple(int(c) for c in counters[message, :4] % M),
                         accel=tuple(int(c) for c in counters[message, 4:] % M))
        pulls.append(ImuPull(k, 1000.0 + 0.01 * k + rng.normal(0, 2e-5), imu.encode()))
    return pulls


def cut(rng: np.random.Generator, n: int) -> list[slice]:
    edges = np.unique(np.concatenate([[0, n], rng.integers(0, n + 1, max(n // 40, 1))]))
    return [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]


@given(st.integers(0, 2 ** 32 - 1), st.integers(2, 300), st.booleans())
@settings(max_examples=60, deadline=None)
def test_unwrapper_is_the_per_pull_rule(seed, n, fast):
    rng = np.random.default_rng(seed)
    pulls = random_pulls(rng, n, fast)
    assume(pulls)                     # every pull lost on the link (two pulls, 5% each): nothing to compare
    records, reference, vector = pull_records(pulls), SequentialUnwrapper(), ImuUnwrapper()
    expected = [reference.observe(p.met, p.imu_message.time_tag, np.array(p.imu_message.gyro + p.imu_message.accel))
                for p in pulls]
    got = [vector.observe(records[part]) for part in cut(rng, len(records))]
    new, skipped, count, counts = (np.array(c) for c in zip(*expected)) if expected else ([],) * 4
    assert np.concatenate([o.is_new for o in got]).tolist() == list(new)
    assert np.concatenate([o.n_skipped for o in got]).tolist() == list(skipped)
    assert np.array_equal(np.concatenate([o.imu_time for o in got]), np.asarray(count) / 250_000)
    assert np.array_equal(np.vstack([o.gyro_angle for o in got]), np.asarray(counts)[:, :4] * GYRO_LSB_RAD)
    assert np.array_equal(np.vstack([o.delta_v for o in got]), np.asarray(counts)[:, 4:] * ACCEL_LSB_M_S)
    assert (vector.stale, vector.skipped) == (reference.stale, reference.skipped)


@pytest.mark.parametrize("passes", [0, 1, unwrap.VECTOR_PASSES, 1000])
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.integers(1, 120), size=st.sampled_from([200, 20_000, 40_000]))
@settings(max_examples=40, deadline=None)
def test_counter_steps_every_path_is_the_sequential_rule(passes, seed, n, size):
    """0 passes: straight to one by one; 1000: the fixpoint always settles; large increments
    defeat the nearest-step shortcut, small ones take it."""
    rng = np.random.default_rng(seed)
    steps = rng.choice([2500, 2500, 5000, 7500, 25_000], n)
    increments = np.rint(np.cumsum(rng.normal(0, size / 4, (n, 8)), axis=0) + rng.uniform(-size, size, 8))
    last_raw = rng.integers(0, M, 8)
    raw = (last_raw + np.cumsum(increments * (steps[:, None] / 2500), axis=0).astype(np.int64)) % M
    last_rate = rng.uniform(-size, size, 8) / 2500
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(unwrap, "VECTOR_PASSES", passes)
        d, rate = unwrap.counter_steps(raw.astype(np.uint16), steps, last_raw.astype(np.uint16), last_rate)
    expected, expected_rate = sequential_counters(raw, steps, last_raw, last_rate)
    assert np.array_equal(d, expected) and np.array_equal(rate, expected_rate)


class SequentialBook:
    """The per-message link bookkeeping rule."""

    def __init__(self) -> None:
        self.last, self.tracker_last, self.lost = None, {}, 0

    def pull(self, seq: int) -> bool:
        if self.last is not None and seq <= self.last:
            return False
        if self.last is not None:
            self.lost += seq - self.last - 1
        self.last = seq
        return True

    def tracker(self, can_id: int, seq: int) -> bool:
        last = self.tracker_last.get(can_id)
        if last is not None and seq == last:
            return False
        if last is not None:
            self.lost += (seq - last - 1) % 256
        self.tracker_last[can_id] = seq
        return True


@given(st.integers(0, 2 ** 32 - 1), st.integers(1, 400))
@settings(max_examples=60, deadline=None)
def test_link_book_is_the_per_message_rule(seed, n):
    """Pulls duplicated at once or late, lost, embedded CRCs broken; tracker seqs repeating,
    jumping and wrapping at 256, on two ids."""
    rng = np.random.default_rng(seed)
    seqs = np.cumsum(rng.choice([1, 1, 1, 2, 5], n)) + int(rng.integers(0, 1000))
    stream = []
    for s in seqs.tolist():
        stream.append(s)
        if rng.random() < 0.05:
            stream.append(s)                               # duplicated
        if rng.random() < 0.05 and len(stream) > 4:
            stream.append(stream[-4])                      # a late copy
    imu = ImuMessage(1, 0xFF, 2, 0, (0, 0, 0, 0), (0, 0, 0, 0)).encode()
    bad = imu[:8] + bytes([imu[8] ^ 1]) + imu[9:]
    corrupt = rng.random(len(stream)) < 0.05
    messages = [ImuPull(s, 0.01 * s, bad if c else imu).encode() for s, c in zip(stream, corrupt)]
    tracker_ids = rng.choice([0x110, 0x111], n).tolist()
    tracker_seq = (np.cumsum(rng.choice([0, 1, 1, 1, 3], n)) % 256).tolist()
    reference, book, kept, kept_trackers = SequentialBook(), LinkBook(), [], []
    fresh = [reference.pull(s) for s in stream]
    expected = [s for s, f, c in zip(stream, fresh, corrupt) if f and not c]
    expected_trackers = [reference.tracker(i, s) for i, s in zip(tracker_ids, tracker_seq)]
    for part in cut(rng, len(messages)):
        kept += book.pulls(messages[part])["pull_seq"].tolist()
    for part in cut(rng, n):
        kept_trackers += book.trackers(tracker_ids[part], tracker_seq[part])
    assert kept == expected and kept_trackers == expected_trackers
    assert book.lost == reference.lost
    assert book.embedded_corrupt == sum(f and c for f, c in zip(fresh, corrupt))


def sequential_rows47(obs_list, tolerance=0.002):
    """Build 4.7's per-pull row: tag 0 for stale, dt from the previous row's tag, the dt check,
    a rate only when this and the previous row passed it (dTheta / 0.01 s)."""
    from fsw_under_test.samples import body_rates
    rows, prev = [], None
    for met, new, angle, valid in obs_list:
        tag = met if new else 0.0
        dt = None if prev is None else tag - prev[0]
        accepted = dt is None or abs(dt - 0.01) <= tolerance
        rate = np.full(3, np.nan)
        if accepted and prev is not None and prev[1]:
            rate = body_rates(angle - prev[2], 0.01, valid & prev[3])[0]
        rows.append((tag, math.nan if dt is None else dt, accepted, rate))
        prev = (tag, accepted, angle, valid)
    return rows


@given(st.integers(0, 2 ** 32 - 1), st.integers(2, 300))
@settings(max_examples=40, deadline=None)
def test_build47_rows_are_the_per_pull_rule(seed, n):
    rng = np.random.default_rng(seed)
    records = pull_records(random_pulls(rng, n, fast=False))
    fsw, got = Build47(), []
    for part in cut(rng, len(records)):
        got.append(fsw.process(fsw.unwrapper.observe(records[part])))
    obs = ImuUnwrapper().observe(records)
    expected = sequential_rows47(zip(obs.met.tolist(), obs.is_new.tolist(), obs.gyro_angle, obs.gyro_valid))
    tag, dt, accepted, rate = (np.array(c) for c in zip(*expected))
    assert np.array_equal(np.concatenate([r.tag for r in got]), tag)
    assert np.array_equal(np.concatenate([r.dt for r in got]), dt, equal_nan=True)
    assert np.concatenate([r.accepted for r in got]).tolist() == accepted.tolist()
    assert fsw.rejected == int(np.sum(~accepted))
    # a batch of rows and one row go through different BLAS kernels: equal to rounding
    got_rate = np.vstack([r.rate for r in got])
    assert np.array_equal(np.isnan(got_rate), np.isnan(rate))
    assert np.allclose(got_rate, rate, rtol=1e-13, atol=1e-13 * np.nanmax(np.abs(rate), initial=0.0), equal_nan=True)


class SequentialFit(WindowBracketFit):
    """The clock fit observing one pull at a time (its per-pull rule)."""

    def observe_one(self, pull_met: float, tau: float, is_new: bool, n_skipped: int) -> None:
        if self.anchor is None:
            self.anchor = (tau, pull_met - self.cfg.latency_s - MINOR_FRAME_S / 2)
            self.u_ref = 0.0
        if is_new and (self._last_tau is None or tau > self._last_tau):
            first = n_skipped if self._last_tau is None else round((tau - self._last_tau) / MESSAGE_PERIOD_S) - 1
            for j in range(max(first, 0), -1, -1):
                self._bracket_one(tau - j * MESSAGE_PERIOD_S, self._lower_met, pull_met)
            self._last_tau = tau
        self._lower_met = self._last_met = pull_met

    def _bracket_one(self, tau: float, lower_met: float | None, upper_met: float) -> None:
        tau_a, met_a = self.anchor
        u = tau - tau_a
        base = met_a + u + self.cfg.latency_s
        hi = upper_met - base + self.cfg.met_resolution_s / 2
        lo = hi - 1.0 if lower_met is None else lower_met - base - self.cfg.met_resolution_s / 2
        row, pred = (u, lo, hi, upper_met), self._delta(u)
        if hi - pred < self._margin + 5 * self.delay_mean_s or lo - pred > -self._margin:
            self.buffer.add(*row)
            self._fresh += 1
            return
        if hi - pred < self._tightest[0]:
            self._tightest[0], self._tightest[1] = hi - pred, row
        if lo - pred > self._tightest[2]:
            self._tightest[2], self._tightest[3] = lo - pred, row


@pytest.mark.parametrize("seed", [1, 2])
def test_clock_fit_brackets_are_the_per_pull_rule(seed):
    """A fast clock (a burst every 67 s) and lost pulls: after every second's update, the same
    constraint buffer, tightest rows and fit from a second's arrays (cut anywhere) as pull by pull."""
    from fsw_inputs import frame_inputs
    from harness.profile import parse_profile
    from harness.scenario import Scenario
    rng = np.random.default_rng(seed)
    profile = parse_profile('[run]\nname = "fit"\nduration_s = 160.0\n[imu_clock]\nrate_error_ppm = -150.0\n')
    unwrapper, vector, reference = ImuUnwrapper(), WindowBracketFit(), SequentialFit()
    for frame in Scenario(profile).major_frames():
        pulls = frame_inputs(frame)[0]
        obs = unwrapper.observe(pulls[rng.random(len(pulls)) > 0.02])
        for part in cut(rng, len(obs)):
            vector.observe(obs.met[part], obs.imu_time[part], obs.is_new[part], obs.n_skipped[part])
        for row in zip(obs.met.tolist(), obs.imu_time.tolist(), obs.is_new.tolist(), obs.n_skipped.tolist()):
            reference.observe_one(*row)
        assert vector._tightest == reference._tightest and vector._fresh == reference._fresh
        vector.update()
        reference.update()
        for name in ("u", "lo", "hi", "met"):
            assert np.array_equal(getattr(vector.buffer, name), getattr(reference.buffer, name))
        assert np.array_equal(vector.beta, reference.beta) and vector.delay_mean_s == reference.delay_mean_s
    assert reference.calibrated and vector.buffer.size > 100


@given(st.integers(0, 2 ** 32 - 1), st.integers(2, 300))
@settings(max_examples=40, deadline=None)
def test_build49_mid_window_tags_are_the_per_pull_rule(seed, n):
    """Before the drift period is known: a new message is tagged mid-window of its pull, a stale
    pull repeats the tag its message got when first read (also across seconds)."""
    from fsw_under_test.build49 import Build49
    rng = np.random.default_rng(seed)
    pulls = random_pulls(rng, n, fast=False)
    assume(pulls)                     # every pull lost on the link: nothing to tag
    records = pull_records(pulls)
    fsw, got = Build49(), []
    for part in cut(rng, len(records)):
        got.append(fsw.sampling_tags(fsw.unwrapper.observe(records[part])))
    obs, first, expected = ImuUnwrapper().observe(records), {}, []
    for met, tau, new in zip(obs.met.tolist(), obs.imu_time.tolist(), obs.is_new.tolist()):
        if new or tau not in first:
            first = {tau: met - 0.01 / 2 - fsw.latency}
        expected.append(first[tau])
    assert np.array_equal(np.concatenate(got), expected)
