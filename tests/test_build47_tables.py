"""Build 4.7 against the paper: Tables 1 and 2 of AAS 06-086, row by row, then an emulated burst.

Inputs are the tables' MET and IMU clock counts; the gyro counters are built from known
per-message angle increments delta[k] (message k = counts 25000 + 2500 k), so the paper's rate
formulas (DeltaTheta_1 / 0.01 s, (DeltaTheta_4 + DeltaTheta_5) / 0.01 s, ...) are closed forms.
"""
from __future__ import annotations

import numpy as np
import pytest

from fsw_inputs import NO_TRACKERS, frame_inputs, pull_records
from harness.profile import parse_profile
from harness.scenario import Scenario
from icd.geometry import GYRO_AXES
from icd.messages import (COUNTER_MODULUS, GYRO_LSB_RAD, SAMPLE_RATE_VALID, SAMPLE_REJECTED,
                          SAMPLE_STALE, SAMPLE_TAG_VALID, ImuMessage, ImuPull)
from fsw_under_test.build47 import Build47

FIRST_COUNT = 25_000
COUNTER_START = 65_400          # the gyro counters wrap inside the tables
# per-message gyro angle increments, counts (gyros A-D); row k is message k's increment
DELTA = np.array([[100 + 7 * k, -200 - 11 * k, 300 + 13 * k, 50 - 17 * k] for k in range(8)])


def table_pulls(mets: list[float], counts: list[int]) -> list[tuple[ImuPull, ImuMessage]]:
    out = []
    for seq, (met, count) in enumerate(zip(mets, counts)):
        k = (count - FIRST_COUNT) // 2500
        gyro = (COUNTER_START + DELTA[:k + 1].sum(axis=0)) % COUNTER_MODULUS
        imu = ImuMessage(seq=k, status=0xFF, mode=0x02, time_tag=count % 65536,
                         gyro=tuple(int(g) for g in gyro), accel=(0, 0, 0, 0))
        out.append((ImuPull(seq, met, imu.encode()), imu))
    return out


def expected_rate(messages: list[int], dt: float = 0.01) -> np.ndarray:
    """Body rate from the summed increments of these messages over dt (pseudo-inverse, not lstsq)."""
    d_angle = DELTA[messages].sum(axis=0) * GYRO_LSB_RAD
    return np.linalg.pinv(GYRO_AXES) @ (d_angle / dt)


def run_rows(mets, counts):
    fsw = Build47()
    report = fsw.on_second(10001, pull_records([pull for pull, _ in table_pulls(mets, counts)]), NO_TRACKERS, [])
    return fsw, fsw.rows, report


def no_rate(rows) -> list[bool]:
    return np.isnan(rows.rate[:, 0]).tolist()


def check_common(rows, mets, counts, tags, dts, accepted, actual_dt):
    assert rows.tag.tolist() == pytest.approx(tags, abs=1e-9)
    assert np.isnan(rows.dt[0])                         # the first row has no dt
    assert rows.dt[1:].tolist() == pytest.approx(dts[1:], abs=1e-9)
    assert rows.accepted.tolist() == accepted
    # the "Actual dt" column: what the IMU clock counts say
    assert np.diff(counts) / 250_000 == pytest.approx(actual_dt[1:])


def test_table_1_sequence():
    mets = [10001.00, 10001.01, 10001.02, 10001.03, 10001.04]
    counts = [25000, 27500, 27500, 32500, 35000]
    fsw, rows, report = run_rows(mets, counts)
    check_common(rows, mets, counts,
                 tags=[10001.00, 10001.01, 0.0, 10001.03, 10001.04],
                 dts=[None, 0.01, -10001.01, 10001.03, 0.01],
                 accepted=[True, True, False, False, True],
                 actual_dt=[None, 0.01, 0.0, 0.02, 0.01])
    assert rows.rate[1] == pytest.approx(expected_rate([1]), rel=1e-12)
    assert no_rate(rows) == [True, False, True, True, True]
    # one stale data point, two rejected (the paper's text under Table 1)
    assert report.stale == 1 and report.rejected == 2 and report.skipped == 0


def test_table_2_sequence():
    mets = [10001.00, 10001.01, 10001.02, 10001.03, 10001.04, 10001.05, 10001.06]
    counts = [25000, 27500, 27500, 30000, 32500, 37500, 40000]
    fsw, rows, report = run_rows(mets, counts)
    check_common(rows, mets, counts,
                 tags=[10001.00, 10001.01, 0.0, 10001.03, 10001.04, 10001.05, 10001.06],
                 dts=[None, 0.01, -10001.01, 10001.03, 0.01, 0.01, 0.01],
                 accepted=[True, True, False, False, True, True, True],
                 actual_dt=[None, 0.01, 0.0, 0.01, 0.01, 0.02, 0.01])
    assert no_rate(rows) == [True, False, True, True, True, False, False]
    assert rows.rate[1] == pytest.approx(expected_rate([1]), rel=1e-12)
    assert rows.rate[5] == pytest.approx(expected_rate([4, 5]), rel=1e-12)
    assert rows.rate[6] == pytest.approx(expected_rate([6]), rel=1e-12)
    # the skip's rate applies 20 ms of angle over 10 ms: it overestimates, by 2x here
    true_rate = expected_rate([4, 5], dt=0.02)
    assert np.linalg.norm(rows.rate[5]) > np.linalg.norm(true_rate)
    assert rows.rate[5] == pytest.approx(2 * true_rate, rel=1e-12)
    assert report.stale == 1 and report.rejected == 2


def test_table_2_published_samples():
    mets = [10001.00 + 0.01 * i for i in range(7)]
    _, _, report = run_rows(mets, [25000, 27500, 27500, 30000, 32500, 37500, 40000])
    flags = report.samples["flags"].tolist()
    assert [bool(f & SAMPLE_REJECTED) for f in flags] == [False, False, True, True, False, False, False]
    assert [bool(f & SAMPLE_STALE) for f in flags] == [False, False, True, False, False, False, False]
    assert [bool(f & SAMPLE_TAG_VALID) for f in flags] == [True, True, False, True, True, True, True]
    assert [bool(f & SAMPLE_RATE_VALID) for f in flags] == [False, True, False, False, False, True, True]
    rated = (report.samples["flags"] & SAMPLE_RATE_VALID) != 0
    assert report.samples["dt"][rated].tolist() == pytest.approx([0.01] * 3)
    assert report.samples["rate"][5] == pytest.approx(expected_rate([4, 5]), rel=1e-6)   # float32 on the wire


# --- an emulated burst (harness.scenario): nothing scripted, truth from the emulator --------

BURST_PROFILE = """
[run]
name = "build47-burst"
duration_s = 70.0
seed = 4
[imu_clock]
rate_error_ppm = -50.0
initial_phase_s = 0.0085          # puts 1 ms before the pulls: the burst comes within 20 s
[[motion.segments]]
duration_s = 1.0e9
rate_deg_s = [0.3, 1.0, -0.5]     # fast enough that counter quantisation stays below 0.2 %
"""


@pytest.fixture(scope="module")
def burst():
    """Per pull: the pull, its Build 4.7 row (tag, dt, accepted, rate) and truth (stale, skipped,
    index); per message: sample MET, angle."""
    fsw, pulls, rows, stale, skipped, index = Build47(), [], [], [], [], []
    sample_met, angle = {}, {}
    for frame in Scenario(parse_profile(BURST_PROFILE)).major_frames():
        t = frame.truth
        sample_met.update(zip(t.msg_index.tolist(), t.msg_sample_met))
        angle.update(zip(t.msg_index.tolist(), t.msg_body_angle))
        records = frame_inputs(frame)[0]
        pulls += [ImuPull(int(r["pull_seq"]), float(r["met"]), b"") for r in records]
        rows.append(fsw.process(fsw.unwrapper.observe(records)))
        stale += t.pull_stale.tolist()
        skipped += t.pull_skipped.tolist()
        index += t.pull_index.tolist()
    rows = {name: np.concatenate([getattr(r, name) for r in rows]) for name in ("tag", "dt", "accepted", "rate")}
    return dict(pulls=pulls, rows=rows, stale=np.array(stale), skipped=np.array(skipped),
                index=np.array(index), sample_met=sample_met, angle=angle, fsw=fsw)


def true_rate(b, i: int) -> np.ndarray:
    """Mean body rate between the messages read by pulls i-1 and i."""
    m0, m1 = b["index"][i - 1], b["index"][i]
    return (b["angle"][m1] - b["angle"][m0]) / (b["sample_met"][m1] - b["sample_met"][m0])


def test_burst_two_rejected_per_stale(burst):
    stale = np.flatnonzero(burst["stale"])
    rejected = np.flatnonzero(~burst["rows"]["accepted"])
    assert len(stale) > 50 and np.all(np.diff(stale) > 1)      # a real burst, isolated stales
    assert set(rejected) == set(stale) | set(stale + 1)
    assert burst["fsw"].rejected == 2 * len(stale) and burst["fsw"].unwrapper.stale == len(stale)


def test_burst_rate_spikes_only_at_skips_always_overestimating(burst):
    rate = burst["rows"]["rate"]
    rated = np.flatnonzero(~np.isnan(rate[:, 0]))
    ratio = np.array([rate[i] @ true_rate(burst, i) / (true_rate(burst, i) @ true_rate(burst, i)) for i in rated])
    n_skipped = burst["skipped"][rated]
    assert n_skipped.sum() > 20
    # Build 4.7 divides (1 + n) messages' angle by 10 ms: the rate is (1 + n) times too large
    assert ratio == pytest.approx(1.0 + n_skipped, rel=0.01)
    assert np.all(ratio[n_skipped > 0] > 1.9)


def find_windows(b, pattern: str) -> list[int]:
    """First pulls of windows whose truth reads like the pattern (N new, S stale, K one skip),
    after a clean pull, as the tables' first row is."""
    sym = "".join("S" if s else "K" if k == 1 else "N" if k == 0 else "X"
                  for s, k in zip(b["stale"], b["skipped"]))
    return [i + 1 for i in range(len(sym) - len(pattern)) if sym.startswith("N" + pattern, i)]


@pytest.mark.parametrize("pattern, accepted, has_rate", [
    ("NNSKN", [True, True, False, False, True], [None, True, False, False, False]),              # Table 1
    ("NNSNNKN", [True, True, False, False, True, True, True], [None, True, False, False, False, True, True]),  # Table 2
])
def test_burst_windows_reproduce_tables(burst, pattern, accepted, has_rate):
    starts = find_windows(burst, pattern)
    assert starts, f"no {pattern} window in the emulated burst"
    for i0 in starts:
        window = slice(i0, i0 + len(pattern))
        rows = {name: column[window] for name, column in burst["rows"].items()}
        tags = [0.0 if c == "S" else p.met for c, p in zip(pattern, burst["pulls"][window])]
        assert rows["tag"].tolist() == tags
        assert rows["dt"][1:].tolist() == [b - a for a, b in zip(tags, tags[1:])]
        assert rows["accepted"].tolist() == accepted
        rated = ~np.isnan(rows["rate"][:, 0])
        assert rated[1:].tolist() == has_rate[1:]
        for j, c in enumerate(pattern[1:], start=1):
            if rated[j]:
                factor = 2.0 if c == "K" else 1.0       # (DeltaTheta_4 + DeltaTheta_5) / 0.01 s
                assert rows["rate"][j] == pytest.approx(factor * true_rate(burst, i0 + j), rel=0.01)
