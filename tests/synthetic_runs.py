"""Synthetic runs with closed-form truth, recorded through the real RunRecorder.

Body angle about y is omega*t + beta*t^2 (t = MET - start), so the true mean rate between two
samples t_p < t_k is omega + beta*(t_p + t_k): a rate computed over the wrong interval is off.
Message m is sampled at start + 0.005 + 0.01*m; pull p (0-based) is at second + 0.01*k.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harness.analysis import score_recording
from harness.profile import ProfileError, parse_profile
from harness.recording import FAULTS, Frames, RunReader, RunRecorder, SecondRecord
from harness.scenario import SecondTruth
from harness.scoring import ScoringSetup, Summary
from icd.bulk import to_records
from icd.messages import (SAMPLE_NEW, SAMPLE_RATE_VALID, SAMPLE_SKIPPED, SAMPLE_STALE, SAMPLE_TAG_VALID,
                          FswSample, FswSecond)

START = 10_000
OMEGA, BETA = 1.0e-3, 2.0e-5      # rad/s, rad/s^2 (about y)
META = {"profile_text": "[run]\nname = 'synthetic'\nduration_s = 1.0\n", "profile_name": "synthetic",
        "fsw": "perfect", "link": "serial", "clock": "virtual", "seed": "7", "start_met": str(START)}


@dataclass
class Synthetic:
    seconds: int = 20
    stale: set[int] = field(default_factory=set)     # pull positions that repeat the previous message
    skip: set[int] = field(default_factory=set)      # pull positions that miss one message
    missing: set[int] = field(default_factory=set)   # pulls the FSW sent no sample for
    tag_offset: dict[int, float] = field(default_factory=dict)     # s added to the FSW's tag
    untrusted: set[int] = field(default_factory=set)  # pull positions whose tag the FSW flags not valid
    rate_offset: dict[int, float] = field(default_factory=dict)    # rad/s added to the FSW's y rate
    messages: dict[int, int] = field(default_factory=dict)         # second -> messages_in_second
    faults: list[str] = field(default_factory=list)                # injected fault per extra frame

    def pulls(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = self.seconds * 100
        pos = np.arange(n)
        met = START + pos // 100 + 0.01 * (pos % 100 + 1)
        step = np.array([0 if p in self.stale else 2 if p in self.skip else 1 for p in pos])
        step[0] = 0
        return pos, met, np.cumsum(step)


def angle(t_met: np.ndarray) -> np.ndarray:
    t = np.asarray(t_met) - START
    out = np.zeros((len(t), 3))
    out[:, 1] = OMEGA * t + BETA * t ** 2
    return out


def sample_met(index: np.ndarray) -> np.ndarray:
    return START + 0.005 + 0.01 * np.asarray(index, float)


def truth_of(s: Synthetic, second: int, pos, met, idx) -> SecondTruth:
    sel = (met > second) & (met <= second + 1.0 + 1e-9)
    msg = np.arange(idx.max() + 3)
    msel = (sample_met(msg) >= second) & (sample_met(msg) < second + 1)
    m, sm = msg[msel], sample_met(msg[msel])
    stale = np.array([p in s.stale for p in pos[sel]])
    att = second + 0.1 * np.arange(1, 11)
    return SecondTruth(
        second=second, pull_seq=pos[sel], pull_met=met[sel], pull_index=idx[sel], pull_stale=stale,
        pull_skipped=np.array([1 if p in s.skip else 0 for p in pos[sel]]),
        msg_index=m, msg_time_tag=(m * 2500) % 65536, msg_sample_met=sm, msg_put_met=sm + 0.0005,
        msg_read_by=np.full(len(m), -1), msg_body_angle=angle(sm), msg_imu_clock=(sm - START) * (1 - 50e-6),
        messages_in_second=s.messages.get(second, 100),
        trk_name=["ast1", "ast2"], trk_epoch_met=np.array([second + 0.1, second + 0.2]),
        trk_tag_met=np.array([second + 0.2, second + 0.3]), trk_q_true=np.tile([0, 0, 0, 1.0], (2, 1)),
        trk_valid=np.array([True, False]), att_met=att, att_q=np.tile([0, 0, 0, 1.0], (10, 1)),
        att_rate=np.tile([0, OMEGA, 0], (10, 1)), gyro_bias_deg_h=np.array([0.55, -0.04, 0.04, -0.03]))


def fsw_samples(s: Synthetic, pos, idx):
    """What a perfect FSW reports (plus the configured offsets): rate over its own previous new."""
    prev_new = None
    for p in pos:
        new = p == 0 or idx[p] != idx[p - 1]
        if p in s.missing:
            continue
        # stale samples keep the repeated message's tag, flagged valid: truth must exclude them
        flags = (SAMPLE_NEW if new else SAMPLE_STALE) | (SAMPLE_SKIPPED if p in s.skip else 0)
        flags |= 0 if p in s.untrusted else SAMPLE_TAG_VALID
        tag = float(sample_met(idx[p])) + s.tag_offset.get(p, 0.0)
        rate = (0.0, 0.0, 0.0)
        if new and prev_new is not None:
            t_k, t_p = sample_met([idx[p], idx[prev_new]])
            wy = OMEGA + BETA * ((t_k - START) + (t_p - START)) + s.rate_offset.get(p, 0.0)
            rate, flags = (0.0, wy, 0.0), flags | SAMPLE_RATE_VALID
        if new:
            prev_new = p
        yield p, FswSample(int(p), flags, 1 if p in s.skip else 0, tag, 0.01, rate)


def fault_frames(faults: list[str], met: float) -> Frames:
    n = len(faults)
    return Frames(np.full(n, -1, np.int16), [b"\x01\x02\x00"] * n, np.full(n, met), np.zeros(n),
                  np.full(n, 1.7e9), np.array([FAULTS.index(f) for f in faults], np.uint8))


def records(s: Synthetic, fsw_counts_offset: int = 0, fsw_stale_scale: int = 1) -> list[SecondRecord]:
    """The FSW reports stale * fsw_stale_scale + fsw_counts_offset stale pulls, 2 corrupted frames;
    the injected faults ride on the first second's downlink."""
    pos, met, idx = s.pulls()
    samples = dict(fsw_samples(s, pos, idx))
    out, stale, skipped = [], 0, 0
    for second in range(START, START + s.seconds):
        truth = truth_of(s, second, pos, met, idx)
        stale += int(truth.pull_stale.sum())
        skipped += int(truth.pull_skipped.sum())
        report = FswSecond(second, s.messages.get(second, 100), 0, stale * fsw_stale_scale + fsw_counts_offset,
                           skipped, 0, 2, 0, -50.0, 200.0)
        down = fault_frames(s.faults, START + 0.5) if second == START else Frames.empty()
        up = Frames(np.full(1, -1, np.int16), [b"\x00"], np.full(1, second + 1.0), np.zeros(1),
                    np.full(1, 1.7e9 + (second - START) * 0.01), np.zeros(1, np.uint8))
        out.append(SecondRecord(second, truth, down, up,
                                samples=to_records(FswSample, [samples[p] for p in truth.pull_seq if p in samples]),
                                messages=[("/fsw/second", second + 1.0, report)]))
    return out


def record(path, s: Synthetic, stop: bool = True, **kw) -> None:
    with RunRecorder(path, META) as rec:
        for r in records(s, **kw):
            rec.write(r)
        if stop:
            rec.event("stopped", START + s.seconds, START + s.seconds, second=START + s.seconds - 1)


def score(path, criteria=(), warmup_s: float = 0.0) -> Summary:
    """The recording scored the way `hil report` scores it (harness.analysis), with this warm-up;
    the attitude warm-up is the recorded profile's."""
    meta = RunReader(path).read_metadata()
    start = float(meta.get("start_met", START))
    try:
        attitude_warmup = parse_profile(meta.get("profile_text", ""), "recording").scoring.attitude_warmup_s
    except ProfileError:
        attitude_warmup = None
    return score_recording(path, ScoringSetup(start, warmup_s, attitude_warmup, criteria, meta.get("profile_name", ""),
                                              meta.get("fsw", ""), meta.get("link", ""), meta.get("clock", ""),
                                              int(meta.get("seed", 0))))
