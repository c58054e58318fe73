"""Build 4.9: rollover handling, rates over skips vs closed form, absolute tags vs emulator truth."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from fsw_inputs import NO_TRACKERS, frame_inputs, pull_records
from harness.profile import load_profile, parse_profile
from harness.scenario import Scenario
from icd.geometry import GYRO_AXES
from icd.messages import (ACCEL_LSB_M_S, GYRO_LSB_RAD, SAMPLE_RATE_VALID, SAMPLE_SKIPPED, SAMPLE_STALE,
                          SAMPLE_TAG_VALID, ImuMessage, ImuPull)
from fsw_under_test.build47 import Build47
from fsw_under_test.build49 import Build49, DriftModel
from fsw_under_test.imu import ImuUnwrapper, MessageCounter, Observations

GYRO_STEP = np.array([720, -300, 450, 31_000])   # counts per message; gyro D steps near half a wrap
ACCEL_STEP = np.array([-40, 12, 5_000, 0])


def synthetic(messages: list[int], mets: list[float], tag0: int = 60_000, gyro0: int = 65_000):
    """Pulls reading message k (k messages after the first) with constant counter steps."""
    out = []
    for seq, (k, met) in enumerate(zip(messages, mets)):
        imu = ImuMessage(seq=k % 256, status=0xFF, mode=0x02, time_tag=(tag0 + 2500 * k) % 65536,
                         gyro=tuple(int(g) for g in (gyro0 + GYRO_STEP * k) % 65536),
                         accel=tuple(int(a) for a in (ACCEL_STEP * k) % 65536))
        out.append((ImuPull(seq, met, imu.encode()), imu))
    return out


# read pattern: stale at 3, a skip of 1 at 5, of 2 at 7, 50 pulls lost on the link (0.5 s) after
# pull 9, then one lost pull next to a skip of 1 by the bus
MESSAGES = [0, 1, 2, 2, 3, 5, 6, 9, 10, 11, 61, 62, 65]
METS = [100.0 + 0.01 * i for i in range(10)] + [100.60, 100.61, 100.63]


@pytest.mark.parametrize("seconds", [[13], [4, 9], [1] * 13])     # how the pulls fall into seconds
def test_unwrapper_across_time_tag_and_counter_rollover(seconds):
    unwrapper, pulls = ImuUnwrapper(), pull_records([p for p, _ in synthetic(MESSAGES, METS)])
    edges = np.cumsum([0] + seconds)
    parts = [unwrapper.observe(pulls[a:b]) for a, b in zip(edges[:-1], edges[1:])]
    imu_time, angle, dv, new, skipped = (np.concatenate([getattr(o, name) for o in parts])
                                         for name in ("imu_time", "gyro_angle", "delta_v", "is_new", "n_skipped"))
    k = np.array(MESSAGES)
    assert (imu_time - imu_time[0]).tolist() == pytest.approx(0.01 * k, abs=1e-12)
    assert angle - angle[0] == pytest.approx(np.outer(k, GYRO_STEP) * GYRO_LSB_RAD, rel=1e-12, abs=1e-15)
    assert dv - dv[0] == pytest.approx(np.outer(k, ACCEL_STEP) * ACCEL_LSB_M_S, rel=1e-12, abs=1e-15)
    assert new.tolist() == [True, True, True, False] + [True] * 9
    # messages read by pulls lost on the link are not messages the bus missed
    assert skipped.tolist() == [0, 0, 0, 0, 0, 1, 0, 2, 0, 0, 0, 0, 1]
    assert unwrapper.stale == 1 and unwrapper.skipped == 4


def closed_form_rate() -> np.ndarray:
    return np.linalg.pinv(GYRO_AXES) @ (GYRO_STEP * GYRO_LSB_RAD / 0.01)


def test_rates_over_skips_and_stales_match_closed_form():
    fsw = Build49()
    samples = fsw.on_second(100, pull_records([p for p, _ in synthetic(MESSAGES, METS)]), NO_TRACKERS, []).samples
    rated = samples[(samples["flags"] & SAMPLE_RATE_VALID) != 0]
    assert rated["pull_seq"].tolist() == [1, 2, 4, 5, 6, 7, 8, 9, 10, 11, 12]   # not the first, the stale
    expected_dt = 0.01 * np.diff([0, 1, 2, 3, 5, 6, 9, 10, 11, 61, 62, 65])
    assert rated["dt"].tolist() == pytest.approx(expected_dt, rel=1e-6)          # float32 on the wire
    for rate in rated["rate"]:
        assert rate == pytest.approx(closed_form_rate(), rel=1e-6)
    rates, dts = Build49().rates.rates(ImuUnwrapper().observe(pull_records([p for p, _ in synthetic(MESSAGES, METS)])))
    assert dts[~np.isnan(dts)].tolist() == pytest.approx(expected_dt, rel=1e-12)   # before the wire's float32
    assert rates[~np.isnan(dts)] == pytest.approx(np.tile(closed_form_rate(), (11, 1)), rel=1e-12)
    assert samples["flags"][3] & SAMPLE_STALE and samples["flags"][7] & SAMPLE_SKIPPED and samples["n_skipped"][7] == 2
    assert np.all(samples["flags"] & SAMPLE_TAG_VALID)


def test_drift_model_trends_period_and_interpolates_offset():
    """Slow IMU losing one message every 200 s: 99-second at 50, 250, 450; the one at 650 is
    lost (link outage), so the next start at 850 spans two drift periods."""
    model, burst = DriftModel(min_clean_run=30), 0
    for second in range(0, 1000):
        is_start = second in (50, 250, 450, 650, 850)
        last_imu = second + 1.0 - 0.01 - 0.01 * burst        # the message just before the boundary
        if is_start:
            burst += 1
        if second == 650:
            continue                                          # that second never reached the model
        model.end_second(second, 99 if is_start else 100, last_imu)
    assert [s.second for s in model.starts] == [50, 250, 450, 850]
    assert model.periods == pytest.approx([200.0, 200.0, 200.0])
    assert model.drift_ppm == pytest.approx(-50.0) and model.drift_period == pytest.approx(200.0)
    # put offset (put MET - IMU time): at a burst start the put is at the boundary (the IMU has
    # lost 4 message periods by 850 s); it then grows 10 ms per t_CD, so a message read by a pull
    # half a period later was put 5 ms later relative to that pull's grid (Eq. 1, sign corrected)
    anchor = model.starts[-1]
    assert model.offset(anchor.met) == pytest.approx(0.04, abs=1e-9)
    assert model.offset(anchor.met + 100.0) - model.offset(anchor.met) == pytest.approx(0.005)


def observations(second: int, last_k: int) -> Observations:
    """Pulls k = 1..last_k of a second, each reading a new message put 4 ms before it."""
    met = second + 0.01 * np.arange(1, last_k + 1)
    z, n = np.zeros((last_k, 4)), np.zeros(last_k, int)
    return Observations(n, met, np.ones(last_k, bool), n, n, met - 0.004, z, z, z.astype(bool), z.astype(bool))


def test_message_count_across_a_lost_last_pull():
    counter = MessageCounter()
    for second, last_k in ((10, 100), (11, 99), (12, 100)):   # second 11's pull at 12.00 is lost
        counts = counter.end_second(second, observations(second, last_k))
        if second == 11:
            assert counts == 100 and not counter.exact       # one message assumed for the lost window
        if second == 12:
            assert counts == 100 and not counter.exact       # its start was guessed too
    assert counter.end_second(13, observations(13, 100)) == 100 and counter.exact


# --- emulated runs against the scenario's truth ----------------------------------------

@dataclass
class RunErrors:
    second: np.ndarray        # second of each tagged sample
    tag_error: np.ndarray     # FSW tag - true sampling MET, s
    rate_error: np.ndarray    # max over axes |rate - true mean rate|, rad/s (rated samples)
    starts: list              # detected burst starts
    last_report: object


def run_emulated(fsw, profile, duration_s: float) -> RunErrors:
    sample_met, angle, seconds, tag_err, rate_err, last_new = {}, {}, [], [], [], None
    for frame in Scenario(profile).major_frames(duration_s):
        t = frame.truth
        sample_met.update(zip(t.msg_index.tolist(), t.msg_sample_met))
        angle.update(zip(t.msg_index.tolist(), t.msg_body_angle))
        report = fsw.on_second(frame.second, frame_inputs(frame)[0], NO_TRACKERS, [])
        for sample, index, stale in zip(report.samples, t.pull_index.tolist(), t.pull_stale):
            if sample["flags"] & SAMPLE_TAG_VALID:
                seconds.append(frame.second)
                tag_err.append(sample["time_tag"] - sample_met[index])
            if sample["flags"] & SAMPLE_RATE_VALID:
                true = (angle[index] - angle[last_new]) / (sample_met[index] - sample_met[last_new])
                rate_err.append(np.abs(sample["rate"] - true).max())
            last_new = last_new if stale else index
    return RunErrors(np.array(seconds), np.array(tag_err), np.array(rate_err),
                     list(getattr(fsw, "model", None).starts), report)


@pytest.fixture(scope="module")
def paper_run() -> RunErrors:
    return run_emulated(Build49(), load_profile("profiles/paper_burst.toml"), 700.0)


def test_paper_burst_tags_within_1ms_rms_once_drift_period_known(paper_run):
    r = paper_run
    assert len(r.starts) >= 3                               # bursts ~200 s apart in 700 s
    known = r.second > r.starts[1].second
    rms = np.sqrt(np.mean(r.tag_error[known] ** 2))
    assert rms < 1e-3, f"tag error RMS {rms * 1e3:.3f} ms"
    # before the drift period is known: mid-window, within half a window plus latency and jitter
    assert np.abs(r.tag_error[~known]).max() < 0.0065
    assert r.last_report.drift_ppm == pytest.approx(-50.0, abs=5.0)
    assert r.last_report.drift_period == pytest.approx(200.0, abs=20.0)


def test_paper_burst_no_rate_spikes(paper_run):
    # EA spin 0.0286 deg/s: a Build 4.7 skip spike is as large as the rate itself
    assert np.degrees(paper_run.rate_error.max()) < 0.005
    assert paper_run.last_report.stale > 100 and paper_run.last_report.skipped > 100
    assert paper_run.last_report.rejected == 0


FAST_PROFILE = """
[run]
name = "fast-100ppm"
duration_s = 400.0
seed = 9
[imu_clock]
rate_error_ppm = 100.0
"""


def test_fast_clock_bursts_start_with_101_and_tags_stay_within_1ms():
    r = run_emulated(Build49(), parse_profile(FAST_PROFILE), 400.0)
    assert len(r.starts) >= 3 and all(s.direction == +1 for s in r.starts)
    known = r.second > r.starts[1].second
    assert np.sqrt(np.mean(r.tag_error[known] ** 2)) < 1e-3
    assert r.last_report.drift_ppm == pytest.approx(100.0, abs=10.0)


def test_build47_on_the_same_burst_spikes_and_mistags():
    """Contrast, so the Build 4.9 thresholds above are known to discriminate."""
    fsw = Build47()
    sample_met, tag_err, stale_pulls = {}, [], 0
    for frame in Scenario(load_profile("profiles/paper_burst.toml")).major_frames(120.0):
        sample_met.update(zip(frame.truth.msg_index.tolist(), frame.truth.msg_sample_met))
        report = fsw.on_second(frame.second, frame_inputs(frame)[0], NO_TRACKERS, [])
        tag_err += [s["time_tag"] - sample_met[i] for s, i in zip(report.samples, frame.truth.pull_index.tolist())
                    if s["flags"] & SAMPLE_TAG_VALID]
        stale_pulls += int(frame.truth.pull_stale.sum())
    assert np.sqrt(np.mean(np.square(tag_err))) > 3e-3      # MET-at-pull tags: ~5 ms late on average
    assert stale_pulls > 0 and report.rejected == 2 * stale_pulls
