"""The `hil` command: exit codes, messages, and rescoring a recorded run."""
from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest

from harness.cli import main

GOOD = """
[run]
name = "cli-test"
duration_s = 6.0
start_met = 7000
seed = 4

[[criteria]]
name = "no valid IMU sample rejected"
metric = "rejected_samples"
max = 0
"""
# a criterion no run can meet: a billion time-tagged samples in six seconds
IMPOSSIBLE = GOOD + """
[[criteria]]
name = "impossible sample count"
metric = "time_tag_samples"
min = 1e9
"""


def _write(tmp: Path, text: str, name: str = "p.toml") -> str:
    path = tmp / name
    path.write_text(text)
    return str(path)


def test_bad_profile_exits_2_naming_file_and_field(tmp_path, capsys):
    path = _write(tmp_path, GOOD.replace("duration_s = 6.0", "duration_s = -6.0"), "bad.toml")
    assert main(["run", path, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "run.duration_s" in err
    assert not (tmp_path / "o").exists()


def test_unknown_profile_field_exits_2(tmp_path, capsys):
    path = _write(tmp_path, GOOD + "\n[imu_clock]\nrate_eror_ppm = 3\n")
    assert main(["run", path, "--out", str(tmp_path / "o")]) == 2
    assert "imu_clock.rate_eror_ppm" in capsys.readouterr().err


def test_missing_profile_exits_2(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nope.toml")]) == 2
    assert "nope.toml" in capsys.readouterr().err


@pytest.mark.parametrize("args", [
    ["run", "p.toml", "--link", "usb"],
    ["run", "p.toml", "--clock", "sundial"],
    ["run", "p.toml", "--duration", "-3"],
    ["run", "p.toml", "--duration", "inf"],
    ["run", "p.toml", "--duration", "nan"],
    ["run", "p.toml", "--duration", "1e-9"],         # no major frame: nothing to run
    ["run", "p.toml", "--seed", "x"],
    ["report"],
    ["fly"],
])
def test_bad_arguments_exit_2(args):
    with pytest.raises(SystemExit) as exit_info:
        main(args)
    assert exit_info.value.code == 2


def test_unknown_fsw_name_exits_2(tmp_path, capsys):
    assert main(["run", _write(tmp_path, GOOD), "--fsw", "build99"]) == 2
    assert "build99" in capsys.readouterr().err


def test_an_output_folder_that_cannot_be_written_exits_2_naming_it(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert main(["run", _write(tmp_path, GOOD), "--out", str(blocker / "o")]) == 2
    err = capsys.readouterr().err
    assert f"cannot write the output folder {blocker / 'o'}" in err and "Not a directory" in err


def test_empty_fsw_command_exits_2_instead_of_running_build49(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["run", _write(tmp_path, GOOD), "--fsw-cmd", "  ", "--out", str(out)]) == 2
    assert "--fsw-cmd is empty" in capsys.readouterr().err
    assert not out.exists()


@pytest.fixture(scope="module")
def failing_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli")
    out = tmp / "out"
    code = main(["run", _write(tmp, IMPOSSIBLE), "--fsw", "build49", "--out", str(out), "--no-progress"])
    return code, out


def test_failing_criterion_exits_1_and_is_named(failing_run, capsys):
    code, out = failing_run
    assert code == 1
    summary = json.loads((out / "summary.json").read_text())
    results = {c["name"]: c["passed"] for c in summary["criteria"]}
    assert results["impossible sample count"] is False
    assert results["no valid IMU sample rejected"] is True


def test_report_rescores_from_the_mcap_alone(failing_run, tmp_path, capsys):
    code, out = failing_run
    again = tmp_path / "rescored"
    assert main(["report", str(out / "run.mcap"), "--out", str(again)]) == code
    printed = capsys.readouterr().out
    assert "FAILED impossible sample count" in printed and str(again) in printed
    first, second = (json.loads((d / "summary.json").read_text()) for d in (out, again))
    assert first["criteria"] == second["criteria"]
    assert first["metrics"] == second["metrics"]
    for name in ("junit.xml", "report.html"):
        assert (again / name).is_file()
    bare = tmp_path / "bare"                       # --no-figures: the same verdict, no plots
    assert main(["report", str(out / "run.mcap"), "--out", str(bare), "--no-figures"]) == code
    assert json.loads((bare / "summary.json").read_text())["metrics"] == first["metrics"]
    assert "data:image/png" in (again / "report.html").read_text()
    assert "data:image/png" not in (bare / "report.html").read_text()


def test_report_on_unreadable_file_exits_2(tmp_path, capsys):
    bogus = tmp_path / "x.mcap"
    bogus.write_bytes(b"not an mcap")
    assert main(["report", str(bogus), "--out", str(tmp_path / "o")]) == 2


def test_fsw_that_cannot_start_breaks_the_run(tmp_path, capsys):
    out = tmp_path / "o"
    code = main(["run", _write(tmp_path, GOOD), "--fsw-cmd", str(tmp_path / "no-such-fsw"), "--out", str(out),
                 "--no-progress"])
    assert code == 3
    printed = capsys.readouterr().out
    assert "run broke" in printed and "no-such-fsw" in printed
    assert "fsw_crash" in (out / "summary.json").read_text()


def test_version_and_exit_codes_in_help(capsys):
    from importlib.metadata import version
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    assert done.value.code == 0 and capsys.readouterr().out.strip() == f"hil {version('messenger-hil')}"
    for command in ([], ["run"], ["montecarlo"], ["report"]):
        with pytest.raises(SystemExit):
            main(command + ["--help"])
        text = capsys.readouterr().out
        assert "exit status:" in text and "3  the run itself broke" in text


def test_profiles_lists_every_shipped_profile_with_its_description(capsys):
    import tomllib
    assert main(["profiles"]) == 0
    listed = dict(line.split(None, 1) for line in capsys.readouterr().out.splitlines())
    folder = Path(__file__).resolve().parent.parent / "profiles"
    expected = {p.stem: tomllib.loads(p.read_text())["run"].get("description", "") for p in folder.glob("*.toml")}
    assert {k: v.strip() for k, v in listed.items()} == expected


def test_validate_checks_without_running(tmp_path, capsys):
    assert main(["validate", _write(tmp_path, GOOD)]) == 0
    assert "valid (cli-test: 6 s of MET, 1 criteria)" in capsys.readouterr().out
    assert not list(tmp_path.glob("**/run.mcap"))
    assert main(["validate", _write(tmp_path, GOOD.replace("seed = 4", "seed = -4"), "neg.toml")]) == 2
    err = capsys.readouterr().err
    assert "neg.toml" in err and "run.seed" in err


@pytest.mark.parametrize("args, message", [
    (["--classic-can"], "--classic-can needs --link can"),
    (["--serial-url", "socket://127.0.0.1:9", "--jobs", "2"], "--serial-url is one port"),
    (["--link", "can", "--serial-url", "socket://127.0.0.1:9"], "--serial-url needs --link serial"),
])
def test_montecarlo_shares_the_link_arguments_of_run(tmp_path, capsys, args, message):
    path = _write(tmp_path, GOOD)
    assert main(["montecarlo", path, "--seeds", "2", "--seed", "5", "--out", str(tmp_path / "mc")] + args) == 2
    assert message in capsys.readouterr().err and not (tmp_path / "mc").exists()


def test_montecarlo_passes_link_arguments_to_each_run(tmp_path):
    from harness.cli import _parser, _passed_link_arguments
    from harness.montecarlo import MonteCarloOptions, run_command
    args = _parser().parse_args(["montecarlo", "p.toml", "--seeds", "3", "--seed", "7", "--link", "can",
                                 "--can-interface", "socketcan", "--can-channel", "vcan0"])
    assert args.first_seed == 7
    options = MonteCarloOptions(Path("p.toml"), tmp_path, link=args.link, extra_args=_passed_link_arguments(args))
    cmd = run_command(options, 8, tmp_path / "seed_8")
    assert cmd[cmd.index("--can-interface") + 1] == "socketcan" and cmd[cmd.index("--can-channel") + 1] == "vcan0"
    assert cmd[cmd.index("--seed") + 1] == "8" and cmd[cmd.index("--link") + 1] == "can"


def test_a_crashed_fsw_s_own_error_reaches_the_console_and_the_report(tmp_path, capsys):
    fsw = "python3 -c 'import sys; sys.exit(\"calibration table missing: gyro D\")'"
    assert main(["run", _write(tmp_path, GOOD), "--fsw-cmd", fsw, "--out", str(tmp_path / "o"), "--no-progress"]) == 3
    assert "calibration table missing: gyro D" in capsys.readouterr().out
    report = (tmp_path / "o" / "report.html").read_text()
    assert "calibration table missing: gyro D" in report and "fsw.stderr.log" in report


def test_criteria_carry_their_metric_s_unit(tmp_path):
    path = _write(tmp_path, GOOD + '\n[[criteria]]\nmetric = "time_tag_error_rms_ms"\nmax = 1.0\n')
    main(["run", path, "--out", str(tmp_path / "o"), "--no-progress"])
    criteria = json.loads((tmp_path / "o" / "summary.json").read_text())["criteria"]
    assert [c["unit"] for c in criteria] == ["", "ms"]
    assert "<td>ms</td>" in (tmp_path / "o" / "report.html").read_text()


@pytest.mark.parametrize("text, message", [
    (GOOD.replace('metric = "rejected_samples"', 'metric = "rejected_sample"'),
     "criteria[0].metric: no metric 'rejected_sample' (did you mean 'rejected_samples'?)"),
    (GOOD.replace('metric = "rejected_samples"', 'metric = "messages_per_second"'), "is a histogram"),
    (GOOD + "\n[scoring]\nwarmup_s = 10\n", "run.duration_s: the run's 6 s of MET end within the 10 s scoring warm-up"),
])
def test_criteria_that_cannot_be_scored_are_bad_profiles(tmp_path, capsys, text, message):
    assert main(["validate", _write(tmp_path, text, "c.toml")]) == 2
    err = capsys.readouterr().err
    assert "c.toml" in err and message in err


def test_a_duration_within_the_warm_up_is_refused_before_anything_starts(tmp_path, capsys):
    assert main(["run", "paper_burst", "--duration", "100", "--out", str(tmp_path / "o")]) == 2
    assert "within the 450 s scoring warm-up" in capsys.readouterr().err
    assert not (tmp_path / "o" / "run.mcap").exists()


@pytest.fixture(scope="module")
def paper_burst_500(tmp_path_factory) -> tuple[int, str, Path]:
    """`hil run paper_burst --duration 500` (Build 4.9, uncalibrated): exit code, console, folder."""
    out = tmp_path_factory.mktemp("paper_burst") / "o"
    console = io.StringIO()
    with contextlib.redirect_stdout(console):
        code = main(["run", "paper_burst", "--duration", "500", "--out", str(out), "--no-progress"])
    return code, console.getvalue(), out


def test_the_metric_registry_is_what_the_docs_list_and_what_runs_write(paper_burst_500):
    from harness.metrics import METRICS, markdown
    doc = Path(__file__).resolve().parent.parent / "docs" / "METRICS.md"
    assert doc.read_text() == markdown()
    written = json.loads((paper_burst_500[2] / "summary.json").read_text())["metrics"]
    assert set(written) <= set(METRICS), set(written) - set(METRICS)
    assert len(written) > 100


def test_an_uncalibrated_pass_says_so_and_names_what_it_found_failing(paper_burst_500):
    """paper_burst loads no gyro calibration: the verdict comes with the notes, on the console,
    in summary.json and beside the banner of the report."""
    code, out, folder = paper_burst_500
    assert code == 0
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["notes"] and summary["notes"][0].startswith("uncalibrated FSW")
    assert summary["metrics"]["gyro_calibration_gap_arcsec"] == 839.0        # Table 7's largest du, dv
    assert all(f"hil: NOTE: {note}" in out for note in summary["notes"])
    report = (folder / "report.html").read_text()
    assert report.index("uncalibrated FSW") < report.index("<table")
    # with the calibration the bias truth already holds, the filter's bias error is small
    assert summary["metrics"]["bias_error_max_deg_h"] < 0.02
