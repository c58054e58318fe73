"""Closed-loop scoring and figures against closed-form synthetic truth (tests/synthetic_control.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from harness.analysis import RunAnalysis, scoring_setup
from harness.metrics import METRICS
from harness.profile import EA_SPIN_DEG_S, ClosedLoopSection, Command, Criterion, parse_profile
from harness.recording.batch import RecordBatch
from harness.report import FigureData, RecordingInfo
from harness.report.collect_control import BURST_HALF_S
from harness.report.envelope import MAX_BINS
from harness.report.figures_control import control_figures
from harness.scoring import Scorer, ScoringSetup, evaluate
from icd.messages import CONTROL_BURNING, CONTROL_CUT_OFF, FswControl
from synthetic_control import START, ControlRun, control_batches, control_records, open_loop

CMD = EA_SPIN_DEG_S
CONTROL_METRICS = {"control_cycles", "wheel_commands_missing", "spin_rate_dip_max_deg_s", "spin_rate_trend_deg_s_per_h",
                   "spin_rate_offset_mean_deg_s", "bias_estimate_trend_deg_h_per_h", "spin_rate_after_command_mean_deg_s",
                   "bias_estimate_after_command_deg_h", "pointing_error_max_deg", "wheel_momentum_max_nms",
                   "tcm_dv_error_mm_s", "tcm_burn_time_s", "tcm_burn_time_error_ms", "tcm_dv_fsw_mm_s"}


def _setup(warmup: float = 10.0, commands=(), **loop) -> ScoringSetup:
    return ScoringSetup(START, warmup, closed_loop=ClosedLoopSection(**loop), commands=tuple(commands))


def _score(run: ControlRun, setup: ScoringSetup, size: int = 128) -> tuple[Scorer, dict]:
    scorer = Scorer(setup)
    for b in control_batches(run, size):
        scorer.add(b)
    return scorer, scorer.metrics()


def _dip(t: np.ndarray, at: float, depth: float, width: float = 20.0) -> np.ndarray:
    """A triangular dip of `depth` centred on `at` (its bottom lands on a cycle end)."""
    return depth * np.clip(1.0 - np.abs(t - at) / width, 0.0, None)


def test_the_metrics_are_registered_scalars_with_units():
    assert CONTROL_METRICS <= set(METRICS)
    assert all(METRICS[k].scalar for k in CONTROL_METRICS)
    assert METRICS["spin_rate_dip_max_deg_s"].unit == "deg/s" and METRICS["tcm_dv_error_mm_s"].unit == "mm/s"


def test_a_known_dip_is_the_dip_and_dips_outside_ea_or_in_the_warm_up_are_not():
    """0.002 deg/s at t = 150 counts; 0.01 in the warm-up, 0.05 in an inertial window and 0.03
    within EA_SETTLE_S of the return to EA do not; after the settling, 0.0015 is inside EA again."""
    def rate(t):
        w = CMD - _dip(t, 150.0, 0.002) - _dip(t, 5.0, 0.01, 4.0) - _dip(t, 320.0, 0.05)
        return w - _dip(t, 700.0, 0.03) - _dip(t, 1100.0, 0.0015)
    cmds = [Command(at_s=300, mode="inertial"), Command(at_s=400, mode="ea")]
    _, m = _score(ControlRun(1200, rate), _setup(10.0, cmds))
    assert m["spin_rate_dip_max_deg_s"] == pytest.approx(0.002, abs=1e-9)
    assert m["control_cycles"] == 50 * 1190           # seconds 10 .. 1199: the cycle ending at t0 is before it
    _, m = _score(ControlRun(1200, rate), _setup(10.0))          # no commands: all EA, the big dips count
    assert m["spin_rate_dip_max_deg_s"] == pytest.approx(0.05, abs=1e-9)


def test_a_negative_spin_command_counts_slower_magnitude_as_the_dip():
    _, m = _score(ControlRun(100, lambda t: -0.02 + _dip(t, 50.0, 0.003)), _setup(0.0, ea_spin_deg_s=-0.02))
    assert m["spin_rate_dip_max_deg_s"] == pytest.approx(0.003, abs=1e-9)


def test_trends_stop_at_the_bias_off_command_and_the_recovery_means_start_600_s_after_it():
    """Before the command at 1000 s the rate falls 3e-4 deg/s per hour and the bias grows 0.2 deg/h
    per hour; afterwards the rate jumps back to the command and the bias is zero."""
    off = 1000.0
    run = ControlRun(1800, lambda t: np.where(t <= off, CMD - 3e-4 * t / 3600,
                                             CMD + np.where(t < off + 600, 1e-3, 0.0)),
                     bias_y=lambda t: 0.5 + 0.2 * t / 3600 if t < off else 0.0)
    _, m = _score(run, _setup(20.0, [Command(at_s=off, bias_estimation=False)]), size=100)
    assert m["spin_rate_trend_deg_s_per_h"] == pytest.approx(-3e-4, rel=1e-7)
    # cycles in (20, 1000): the mean of -3e-4 t / 3600 over the cycle ends 20.02 .. 999.98
    assert m["spin_rate_offset_mean_deg_s"] == pytest.approx(-3e-4 * (20.02 + 999.98) / 2 / 3600, rel=1e-9)
    assert m["bias_estimate_trend_deg_h_per_h"] == pytest.approx(0.2, rel=1e-9)
    assert m["spin_rate_after_command_mean_deg_s"] == pytest.approx(CMD, abs=1e-12)
    assert m["bias_estimate_after_command_deg_h"] == 0.0
    _, m = _score(run, _setup(20.0))
    assert "spin_rate_after_command_mean_deg_s" not in m and "bias_estimate_after_command_deg_h" not in m
    assert m["spin_rate_trend_deg_s_per_h"] > 0             # without the command the window runs to the end


def test_pointing_and_momentum_maxima_and_missing_wheel_commands():
    """Sun error 0.7 deg in EA (5 deg inside the inertial window does not count); momentum |(5, 12, 0)|
    = 13 inside the inertial window counts (any mode); 7 scored cycles unanswered (3 more in the
    warm-up do not count) and the last, still pending at the end, does; 50 late answers (in the
    next record) are answers."""
    sun = lambda t: np.where(np.isclose(t, 60.0), 0.7, 0.0) + np.where(np.isclose(t, 250.0), 5.0, 0.0)
    mom = lambda t: np.outer(np.isclose(t, 250.0), [5.0, 12.0, 0.0]) + np.outer(np.isclose(t, 80.0), [3.0, 4.0, 0.0])
    missing = {2, 3, 4, 1000, 1001, 2222, 3000, 4049, 4050, 14_990}      # the last: still pending at the end
    run = ControlRun(100 * 3, lambda t: np.full(len(t), CMD), sun, mom, missing=missing, late=set(range(6000, 6050)))
    _, m = _score(run, _setup(10.0, [Command(at_s=200, mode="inertial")]), size=37)
    assert m["pointing_error_max_deg"] == pytest.approx(0.7)
    assert m["wheel_momentum_max_nms"] == pytest.approx(13.0)
    assert m["wheel_commands_missing"] == 7


def _burn_run(over_mm_s: float = 3.0, fsw_error_mm_s: float = 1.5) -> tuple[ControlRun, float, float]:
    """Command at t = 100 for 2 m/s; 0.05 m/s^2 along a fixed inertial axis, valves open over N cycles
    so that the true dV is 2 m/s + over; dv starts at (1, 2, 3) (an earlier burn) and drifts along y
    until the command (so the dV at the command is not the batch's first)."""
    target, accel, axis = 2.0, 0.05, np.array([0.6, 0.0, 0.8])
    true = target + over_mm_s / 1e3
    n = int(round(true / (accel * 0.02)))
    accel = true / (n * 0.02)

    def cycles(t):
        return np.clip(np.round((t - 100.0) / 0.02), 0, n)

    def fsw(i: int) -> FswControl:
        frame_end_dv = accel * 0.02 * cycles(np.array([i + 1.0]))[0]
        cut = i + 1.0 >= 100.0 + n * 0.02
        flags = CONTROL_CUT_OFF if cut else CONTROL_BURNING if i >= 100 else 0
        dv = frame_end_dv + (fsw_error_mm_s / 1e3 if cut else 0.0)
        return FswControl(START + i, 2, flags, (0.0, 0.0, 0.0), (0.0, -1.0, 0.0), dv,
                          START + 100.0 + n * 0.02 if cut else math.nan)

    def dv(t):
        drift = np.outer(1e-3 * np.minimum(t, 100.0), [0.0, 1.0, 0.0])
        return np.array([1.0, 2.0, 3.0]) + drift + np.outer(accel * 0.02 * cycles(t), axis)

    def valves(t):                               # thrusters 1 and 3 open at the ends of the N burn cycles
        return ((t > 100.0 + 1e-9) & (t < 100.0 + n * 0.02 + 1e-9)).astype(np.uint8) * 5

    run = ControlRun(200, lambda t: np.full(len(t), CMD), dv=dv, valves=valves, fsw=fsw)
    return run, n * 0.02, target


def test_a_known_burn_gives_the_known_dv_burn_time_and_fsw_errors():
    run, span, target = _burn_run(3.0, 1.5)
    _, m = _score(run, _setup(10.0, [Command(at_s=100, tcm_dv_m_s=2.0)]), size=60)
    assert m["tcm_dv_error_mm_s"] == pytest.approx(3.0, abs=1e-6)
    assert m["tcm_burn_time_s"] == pytest.approx(span, abs=1e-9)
    assert m["tcm_burn_time_error_ms"] == pytest.approx(1e3 * (span - target / ((target + 3e-3) / span)), abs=1e-6)
    assert m["tcm_burn_time_error_ms"] == pytest.approx(60.0, abs=1e-3)        # 3 mm/s at 0.05 m/s^2
    assert m["tcm_dv_fsw_mm_s"] == pytest.approx(1.5, abs=1e-6)
    run, _, _ = _burn_run(-2.0, -0.5)
    _, m = _score(run, _setup(10.0, [Command(at_s=100, tcm_dv_m_s=2.0)]))
    assert m["tcm_dv_error_mm_s"] == pytest.approx(-2.0, abs=1e-6)
    assert m["tcm_dv_fsw_mm_s"] == pytest.approx(-0.5, abs=1e-6)
    _, m = _score(run, _setup(10.0))
    assert not {k for k in m if k.startswith("tcm_")}


def test_criteria_can_judge_the_closed_loop_metrics():
    _, m = _score(ControlRun(60, lambda t: CMD - _dip(t, 30.0, 0.002)), _setup(10.0))
    results = evaluate([Criterion(metric="spin_rate_dip_max_deg_s", max=0.001)], m)
    assert not results[0].passed and results[0].value == pytest.approx(0.002) and results[0].unit == "deg/s"


def test_open_loop_records_get_no_closed_loop_metric_and_the_same_metrics_as_before():
    recs = control_records(ControlRun(60, lambda t: CMD - _dip(t, 30.0, 0.002), stale={3000}, bias_y=lambda t: 0.1))
    plain = [open_loop(r) for r in recs]
    before, after = Scorer(ScoringSetup(START, 10.0)), Scorer(_setup(10.0, [Command(at_s=30, bias_estimation=False)]))
    for s in (before, after):
        s.add(RecordBatch(plain))
    mb, ma = before.metrics(), after.metrics()
    assert not CONTROL_METRICS & set(ma)
    assert mb.keys() == ma.keys() and all(mb[k] == ma[k] or mb[k] is ma[k] for k in mb)


def test_the_burst_window_is_the_first_burst_after_the_warm_up_plus_minus_300_s_exactly():
    """Bursts at 50 s (warm-up), 400.5..420.5 s and 610.5 s: the window is [100.5, 720.5] s at 50 Hz."""
    stale = {5049, 40049, 41049, 42049, 61049}
    run = ControlRun(900, lambda t: CMD - 1e-5 * t, stale=stale)
    d = _figures(run, _setup(100.0))
    w = d.control.burst
    assert w.complete and w.start == START + 400.5 and w.end == START + 420.5
    assert w.met[0] == START + 400.5 - BURST_HALF_S and w.met[-1] == START + 420.5 + BURST_HALF_S
    assert len(w.met) == 31001 and np.all(np.diff(w.met) > 0)
    assert np.allclose(w.rate, CMD - 1e-5 * (w.met - START))
    assert w.shown_spans() == [(START + 400.5, START + 420.5), (START + 610.5, START + 610.5)]


def _figures(run: ControlRun, setup: ScoringSetup, span: float | None = None) -> FigureData:
    scorer = Scorer(setup)
    d = FigureData(START, span or run.seconds, scorer.t0, scorer.t0, scorer.timeline)
    for b in control_batches(run):
        d.add(b, scorer.add(b))
    return d


def test_the_control_figures_render_for_a_closed_loop_run_and_not_for_an_open_loop_one(tmp_path):
    run, _, _ = _burn_run()
    run.stale, run.bias_y = {3000, 3001, 15000}, (lambda t: 0.1 * t / 3600)
    setup = _setup(10.0, [Command(at_s=100, tcm_dv_m_s=2.0), Command(at_s=170, bias_estimation=False)])
    figs = control_figures(_figures(run, setup))
    assert set(figs) == {"Bias estimate and ground commands", "Spin rate against the command",
                         "Spin rate through a burst", "TCM burn"}
    assert all(png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000 for png in figs.values())
    for name, recs in (("closed", control_records(run)), ("open", [open_loop(r) for r in control_records(run)])):
        analysis = RunAnalysis(setup, 200.0, tmp_path / name)
        for r in recs:
            analysis.add(r)
        summary, paths = analysis.finish([], RecordingInfo("x.mcap", {}, {}, True))
        html = paths["report"].read_text()
        assert ("<h2>Closed loop</h2>" in html) == (name == "closed")
        assert ('alt="TCM burn"' in html) == (name == "closed")
        assert ("tcm_dv_error_mm_s" in summary.metrics) == (name == "closed")


def test_the_control_figures_render_without_a_burst_or_fsw_messages():
    figs = control_figures(_figures(ControlRun(100, lambda t: np.full(len(t), CMD)), _setup(10.0)))
    assert set(figs) == {"Bias estimate and ground commands", "Spin rate against the command",
                         "Spin rate through a burst"}
    assert all(png[:4] == b"\x89PNG" for png in figs.values())


def test_an_80_hour_envelope_keeps_a_single_low_cycle_visible():
    span = 80 * 3600.0
    run = ControlRun(3, lambda t: np.where(np.isclose(t, 1.5), CMD - 0.004, CMD))
    d = FigureData(START, span, START, START)
    recs = control_records(run)
    for k, r in enumerate(recs):                  # one second at the start, middle and end of 80 h
        r.truth.control["met"] += k * span / 2
        d.add(RecordBatch([r]), Scorer(ScoringSetup(START)).add(RecordBatch([r])))
    x, lo, hi, _ = d.control.spin.series()
    assert len(d.control.spin.lo) <= MAX_BINS + 1 and lo.min() == pytest.approx(CMD - 0.004)


def test_the_profile_reaches_the_scorer(tmp_path):
    text = ("[run]\nname = 'cl'\nduration_s = 2000\n[scoring]\nwarmup_s = 100\n[closed_loop]\nea_spin_deg_s = 0.02\n"
            "[[commands]]\nat_s = 1000\nbias_estimation = false\n")
    setup = scoring_setup(parse_profile(text, "cl.toml"), {"start_met": str(START)})
    assert setup.closed_loop.ea_spin_deg_s == 0.02 and setup.commands[0].bias_estimation is False
    assert Scorer(setup).timeline.bias_off_met == START + 1000
