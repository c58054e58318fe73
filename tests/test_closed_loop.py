"""The closed loop end to end, run by `hil` as a user would: the paper's closed-loop observations
must emerge from the models (AAS 06-086 Figs 9 and 13, the TCM's burn termination), judged
against the dynamics' truth channels, over serial and CAN.

Runs are shared per module, each (profile, FSW, link) run once: the TCM profile (160 s) per build
and Build 4.9 over CAN, the EA profile cut to 740 s per build (bursts at ~88, ~286, ~484 and
~688-717 s: the last in the scored part after the 600 s warm-up, the first three with the 150 s
after each that the Fig 9 tests read), and Build 4.7 with bias estimation commanded off. They are
started together when the module's first test starts (only those the selected tests read), one
per core at a time (a virtual-time run is the harness and the FSW taking turns: about one core);
each test waits for the runs it reads, and the real-time test waits for all of them first."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from harness import netns
from harness.options import RunOptions
from harness.profile import EA_SPIN_DEG_S, load_profile
from harness.runner import run
from icd.messages import FswAttitude, FswControl
from run_pool import RunPool, wanted
from run_tables import load

ROOT = Path(__file__).parent.parent
EA = ROOT / "profiles" / "ea_closed_loop.toml"
TCM = ROOT / "profiles" / "tcm_closed_loop.toml"
EA_DURATION = "740"


def hil(profile: Path, fsw: str, out: Path, *extra: str) -> tuple[subprocess.CompletedProcess, dict, Path]:
    done = subprocess.run([sys.executable, "-m", "harness.cli", "run", str(profile), "--fsw", fsw, "--out", str(out),
                           "--no-progress", "--no-figures", *extra], cwd=ROOT, capture_output=True, text=True,
                          timeout=900)
    return done, json.loads((out / "summary.json").read_text()), out


def failed(summary: dict, profile: Path) -> set[str]:
    """The metrics of the criteria that failed (summary.json names criteria; the profile maps names to metrics)."""
    names = {c["name"] for c in summary["criteria"] if not c["passed"]}
    return {c.metric for c in load_profile(profile).criteria if c.label in names}


def bias_off_profile(folder: Path) -> Path:
    """The EA profile with a ground command turning bias estimation off at 610 s."""
    profile = folder / "ea_bias_off.toml"
    profile.write_text(EA.read_text() + "\n[[commands]]\nat_s = 610.0\nbias_estimation = false\n")
    return profile


# fixture -> the runs it reads: key -> (profile (or how to write it into a folder), fsw, arguments)
RUNS: dict[str, dict[tuple[str, ...], tuple[Path | Callable[[Path], Path], str, tuple[str, ...]]]] = {
    "ea_runs": {("ea", "build47"): (EA, "build47", ("--duration", EA_DURATION)),
                ("ea", "build49"): (EA, "build49", ("--duration", EA_DURATION))},
    "tcm_runs": {("tcm", "build47"): (TCM, "build47", ()),
                 ("tcm", "build49"): (TCM, "build49", ())},
    "tcm_can_run": {("tcm", "build49", "can"): (TCM, "build49", ("--link", "can"))},
    "bias_off_run": {("bias-off", "build47"): (bias_off_profile, "build47", ("--duration", "680"))},
}


@pytest.fixture(scope="module")
def pool(request, tmp_path_factory):
    def job(folder: Path, profile, fsw: str, extra: tuple[str, ...]):
        return hil(profile if isinstance(profile, Path) else profile(folder), fsw, folder / "out", *extra)
    runs, needed = RunPool(), wanted(request)
    for name, jobs in RUNS.items():
        if name in needed and not (name == "tcm_can_run" and not netns.unshare_available()):
            for key, (profile, fsw, extra) in jobs.items():
                runs.submit(key, job, tmp_path_factory.mktemp("-".join(key)), profile, fsw, extra)
    yield runs
    runs.close()


@pytest.fixture
def quiet_host(pool):
    """For timing-sensitive tests: none of this module's runs still going."""
    pool.drain()


@pytest.fixture
def ea_runs(pool):
    return {fsw: pool.get(("ea", fsw)) for fsw in ("build47", "build49")}


@pytest.fixture
def tcm_runs(pool):
    return {fsw: pool.get(("tcm", fsw)) for fsw in ("build47", "build49")}


@pytest.fixture
def tcm_can_run(pool):
    if not netns.unshare_available():
        pytest.skip("no private network namespace here for udp_multicast")
    return pool.get(("tcm", "build49", "can"))


@pytest.fixture
def bias_off_run(pool):
    return pool.get(("bias-off", "build47"))


def spin_deg_s(out: Path) -> tuple[np.ndarray, np.ndarray, object]:
    run = load(out / "run.mcap")
    control = np.concatenate([t.control for t in run.batch.truths])
    return control["met"], np.degrees(control["rate"][:, 1]), run


def bursts(run) -> list[tuple[float, float]]:
    """(first, last) second with a stale or skipped pull, for each burst (gaps under 60 s join)."""
    seconds = [t.second for t in run.batch.truths if t.pull_stale.any() or (t.pull_skipped > 0).any()]
    out = []
    for s in seconds:
        if out and s - out[-1][1] < 60:
            out[-1][1] = s
        else:
            out.append([s, s])
    return [(a, b + 1.0) for a, b in out]


@pytest.mark.slow
def test_ea_closed_loop_fails_build47_on_the_dip_the_bias_and_the_spin_level_and_passes_build49(ea_runs):
    done, summary, _ = ea_runs["build47"]
    assert done.returncode == 1, done.stdout + done.stderr
    assert failed(summary, EA) >= {"spin_rate_dip_max_deg_s", "bias_error_max_deg_h", "spin_rate_offset_mean_deg_s"}
    for c in summary["criteria"]:
        if not c["passed"]:
            assert c["name"] in done.stdout
    done, summary, _ = ea_runs["build49"]
    assert done.returncode == 0, done.stdout + done.stderr
    m = summary["metrics"]
    assert m["wheel_commands_missing"] == 0 and m["control_cycles"] == (int(EA_DURATION) - 600) * 50   # 600 s warm-up


@pytest.mark.slow
def test_fig9_dip_appears_at_every_burst_with_build47_and_not_with_build49(ea_runs):
    """The true spin rate (truth, 50 Hz) in each burst and the 60 s after it: Build 4.7's
    controller believes the skips' doubled rates and slows the spin, then recovers before the
    next burst; Build 4.9's rate never leaves the command by more than its noise."""
    for fsw, (low, recovered) in {"build47": (-5e-4, 5e-5), "build49": (-5e-5, 5e-5)}.items():
        met, spin, run = spin_deg_s(ea_runs[fsw][2])
        found = bursts(run)
        assert len(found) >= 3
        for first, last in found[:-1]:
            inside = (met >= first) & (met <= last + 60.0)
            dip = (spin[inside] - EA_SPIN_DEG_S).min()
            if fsw == "build47":
                assert dip < low, (first, dip)
            else:
                assert dip > low, (first, dip)
            before_next = (met > last + 120.0) & (met < last + 150.0)
            assert abs(np.median(spin[before_next]) - EA_SPIN_DEG_S) < recovered


@pytest.mark.slow
def test_fig9_two_phases_the_dip_rises_back_and_the_tail_holds_the_spin_low(ea_runs):
    """AAS 06-086 on Fig 9: a marked decrease during the burst's noisy part and a rise back, then
    10-15 s slightly below the steady state through the tail (one skip and one stale a second),
    then back. From the truth of Build 4.7's run: the burst's seconds by their anomaly count."""
    met, spin, run = spin_deg_s(ea_runs["build47"][2])
    counts = {t.second: int(t.pull_stale.sum() + (t.pull_skipped > 0).sum()) for t in run.batch.truths}
    for first, last in bursts(run)[:-1]:
        noisy_end = max(s for s in range(int(first), int(last)) if counts[s] >= 5) + 1.0
        tail = [s for s in range(int(noisy_end), int(last)) if counts[s]]
        assert len(tail) >= 8                                        # the tail: ~12 s, ~2 anomalies a second
        offset = spin - EA_SPIN_DEG_S
        dip = offset[(met >= first) & (met <= noisy_end + 3.0)].min()
        held = offset[(met >= last - 5.0) & (met <= last)].mean()    # the tail's last seconds
        back = offset[(met >= last + 20.0) & (met <= last + 30.0)].mean()
        assert dip < -1.5e-3                                         # phase 1: marked
        assert dip / 2 < held < -3e-4                                # risen back, yet held below: phase 2
        assert abs(back) < 1e-4                                      # and back once the tail ends


@pytest.mark.slow
def test_build47_holds_the_spin_below_the_command_on_average_and_build49_does_not(ea_runs):
    """The spin's level (no trend: the skip rate is constant; docs/FIGS_2_3.md). Build 4.7's
    50 Hz rate takes a skipped message's 20 ms of angle over 10 ms; its rate loop (unity gain at
    low frequency) slows the true spin by the excess, on average. Bracket from truth alone: each
    skip whose pull and the pull before it follow no stale (Table 1: those two are rejected) adds
    at least half a put of angle to its 20 ms cycle; none adds more than one put over the two
    cycles its spike is flown (a cycle without a rate holds the last)."""
    m49 = ea_runs["build49"][1]["metrics"]["spin_rate_offset_mean_deg_s"]
    m47 = ea_runs["build47"][1]["metrics"]["spin_rate_offset_mean_deg_s"]
    run = load(ea_runs["build47"][2] / "run.mcap")
    t0 = run.batch.truths[0].second + 600                     # the profile's warm-up
    stale = np.concatenate([t.pull_stale for t in run.batch.truths])
    skip = np.concatenate([t.pull_skipped for t in run.batch.truths]) > 0
    second = np.concatenate([np.full(len(t.pull_stale), t.second) for t in run.batch.truths])
    accepted = skip.copy()
    accepted[1:] &= ~stale[:-1]
    accepted[2:] &= ~stale[:-2]
    scored = second >= t0
    span = float(second[scored].max() + 1 - t0)
    lower = 0.01 * EA_SPIN_DEG_S * accepted[scored].sum() / span
    upper = 0.04 * EA_SPIN_DEG_S * skip[scored].sum() / span
    assert lower > 1e-5
    assert -upper < m47 < -lower
    assert abs(m49) < lower / 5


@pytest.mark.slow
def test_each_cycles_command_acts_on_the_next_cycle(ea_runs):
    """Lockstep: the motor torque the dynamics applied over cycle k + 1 is the WHEEL_CMD that
    answered CYCLE k (nothing near the wheels' limits here, so nothing is clipped)."""
    run = load(ea_runs["build49"][2] / "run.mcap")
    commands = np.concatenate([r.wheel_cmds for r in run.batch.records if len(r.wheel_cmds)])
    applied = np.concatenate([t.control for t in run.batch.truths])["wheel_torque"]
    assert len(commands) == len(applied)
    assert np.array_equal(applied[1:], commands["torque"][:-1].astype(float))
    assert np.all(applied[0] == 0.0)                     # the first cycle flies before any command


@pytest.mark.slow
def test_tcm_fails_build47_on_the_dv_and_passes_build49(tcm_runs):
    done, summary, _ = tcm_runs["build47"]
    assert done.returncode == 1, done.stdout + done.stderr
    assert "tcm_dv_error_mm_s" in failed(summary, TCM)
    m = summary["metrics"]
    # the over-burn is the dV Build 4.7's 50 Hz path dropped with the rejected samples
    assert m["tcm_dv_error_mm_s"] > 50.0 and m["tcm_dv_fsw_mm_s"] == pytest.approx(-m["tcm_dv_error_mm_s"], abs=2.0)
    done, summary, _ = tcm_runs["build49"]
    assert done.returncode == 0, done.stdout + done.stderr
    assert abs(summary["metrics"]["tcm_dv_error_mm_s"]) < 2.0


@pytest.mark.slow
def test_closed_loop_over_can_gives_the_serial_run_bit_for_bit(tcm_runs, tcm_can_run):
    done, summary, out = tcm_can_run
    assert done.returncode == 0, done.stdout + done.stderr
    a, b = load(tcm_runs["build49"][2] / "run.mcap"), load(out / "run.mcap")
    for name in ("wheel_cmds", "thruster_cmds", "samples"):
        assert all(getattr(x, name).tobytes() == getattr(y, name).tobytes()       # bytes: NaN rates compare equal
                   for x, y in zip(a.batch.records, b.batch.records))
    ca = np.concatenate([t.control for t in a.batch.truths])
    cb = np.concatenate([t.control for t in b.batch.truths])
    assert ca.tobytes() == cb.tobytes()
    assert [m.to_dict() for m in a.messages(FswControl)] == [m.to_dict() for m in b.messages(FswControl)]


def test_closed_loop_realtime_answers_every_cycle_in_time(quiet_host, tmp_path):
    profile = tmp_path / "tcm.toml"                                # scored from 1 s: 3 of its 4 s
    profile.write_text(TCM.read_text().replace("warmup_s = 30.0", "warmup_s = 1.0"))
    done, summary, _ = hil(profile, "build49", tmp_path, "--clock", "realtime", "--duration", "4")
    assert done.returncode in (0, 1), done.stdout + done.stderr     # 4 s: no burn to score yet
    run = load(tmp_path / "run.mcap")
    stopped = [e for e in run.events if e.kind == "stopped"][-1]
    assert stopped.details["late_commands"] <= 2                    # a host stall may cost a cycle
    assert summary["metrics"]["wheel_commands_missing"] == 0
    assert summary["metrics"]["control_cycles"] == 3 * 50
    lag = np.concatenate([r.pacing["wall_lag"] for r in run.batch.records if len(r.pacing)])
    assert np.nanmedian(lag) < 1e-3


def test_replay_refuses_a_closed_loop_recording(tcm_runs, tmp_path):
    done = subprocess.run([sys.executable, "-m", "harness.cli", "replay", str(tcm_runs["build49"][2] / "run.mcap"),
                           "--fsw", "build47", "--out", str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 2 and "closed-loop recording cannot be replayed" in done.stderr


OPEN_LOOP_FSW = """import sys
sys.path.insert(0, {root!r})
from fsw_under_test import build49
from fsw_under_test.runtime import fsw_params, main
fsw = build49.from_params(fsw_params())
fsw.control = None                      # an open-loop FSW: it answers SYNC, never CYCLE
main(fsw)
"""


def test_an_open_loop_fsw_in_a_closed_loop_profile_is_a_dead_link_naming_the_command(quiet_host, tmp_path):
    """Build 4.9 without its control task answers SYNC only: the harness waits for WHEEL_CMD, then
    ends the run (exit 3)."""
    script = tmp_path / "open_loop_fsw.py"
    script.write_text(OPEN_LOOP_FSW.format(root=str(ROOT)))
    result = run(load_profile(TCM), RunOptions(fsw=f"{sys.executable} {script}", out_dir=tmp_path / "run",
                                               progress=False, figures=False, ack_timeout_s=2.0))
    assert result.exit_code == 3 and "WHEEL_CMD(10000, cycle 0)" in result.broken_detail, result.broken_detail


@pytest.mark.slow
def test_bias_estimation_off_zeroes_the_estimate_and_the_true_spin_follows(bias_off_run):
    """Fig 3's end, on a short run: after the ground command the estimate is zero (and stays), and
    the controller then holds "IMU rate - 0" at the command, so the true spin settles at the
    command less the true body bias about +Y (truth), within the gyro noise."""
    done, summary, out = bias_off_run
    assert done.returncode in (0, 1), done.stdout + done.stderr
    met, spin, run = spin_deg_s(out)
    after = [m for m in run.messages(FswControl) if m.second >= 10000 + 609]
    assert after and all(not m.flags & 0x01 for m in after)                   # CONTROL_BIAS_ESTIMATION cleared
    assert all(m.bias == (0.0, 0.0, 0.0) for m in run.messages(FswAttitude) if m.second >= 10000 + 609)
    # the command is due at MET 10610.0: the cycle ending then is the last of second 10609
    before = [m.bias[1] for m in run.messages(FswAttitude) if 10000 + 550 <= m.second < 10000 + 609]
    assert min(before) > 0.1                                                  # it was estimating ~0.2 deg/h
    true_bias_y = run.batch.truths[-1].bias_body_deg_h[1] / 3600.0           # deg/s
    settled = (met > 10000 + 650) & (met < 10000 + 672)                       # before the next burst
    assert np.mean(spin[settled]) == pytest.approx(EA_SPIN_DEG_S - true_bias_y, abs=2e-6)
