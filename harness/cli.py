"""The `hil` command: `hil run PROFILE ...` runs a test, `hil report RUN.mcap` rescores a recorded one,
`hil recover RUN.mcap` finishes a recording whose harness was killed, `hil montecarlo PROFILE
--seeds N ...` runs a profile over N seeds and reports the ensemble, `hil profiles` lists the
shipped profiles, `hil validate PROFILE` checks one, `hil export RUN.mcap --format F --out FILE` writes
a recording's bus frames to a python-can log, `hil replay RUN.mcap --fsw ... --out DIR` plays its
downlink into an FSW and scores that FSW against the recorded truth, `hil calibrate RUN.mcap --out DIR`
calibrates gyros and trackers from a recorded maneuver (ground.calibration). The running commands share one
set of link arguments.

Exit status: 0 every criterion passed, 1 a criterion failed, 2 bad profile or arguments,
3 the run itself broke (FSW crash, dead link, interrupted, no private network namespace).
"""
from __future__ import annotations

import argparse
import importlib.metadata
import math
import os
import sys
from pathlib import Path

import can
import serial

from harness import netns
from harness.fsw_process import BUILTIN_FSWS, EXTERNAL
from harness.links import can_needs_private_netns
from harness.profile import ProfileError, load_profile, shipped_profiles

EXIT_PASS, EXIT_BAD_INPUT, EXIT_BROKEN = 0, 2, 3


EXIT_CODES = """exit status:
  0  every criterion passed
  1  a criterion failed
  2  bad profile or arguments (one line names the file and field)
  3  the run itself broke: FSW crash, dead link, interrupted, no private network namespace"""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hil", description="IMU interface timing HIL bench", epilog=EXIT_CODES,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, summary: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=summary, description=summary, epilog=EXIT_CODES,
                              formatter_class=argparse.RawDescriptionHelpFormatter)

    r = command("run", "run a profile against an FSW")
    _profile_argument(r)
    _fsw_arguments(r)
    r.add_argument("--seed", type=int, help="device seed (default: the profile's)")
    r.add_argument("--tap", type=Path, metavar="FILE",
                   help="CAN: also write every bus frame live through python-can (.blf .asc .log .csv ...)")
    _run_arguments(r, "out/<profile name>")
    _montecarlo_parser(command)
    p = command("report", "score a recorded run again (its profile is in the recording)")
    p.add_argument("mcap", type=Path, help="the run's run.mcap")
    p.add_argument("--out", type=Path, required=True, help="folder for summary.json, junit.xml, report.html")
    p.add_argument("--no-figures", action="store_true", help="report.html without plots")
    v = command("recover", "finish a recording cut short (harness killed) so standard readers open it")
    v.add_argument("mcap", type=Path, help="the unfinished run.mcap")
    v.add_argument("--out", type=Path, help="the finished copy (default RUN.recovered.mcap beside it)")
    command("profiles", "list the shipped profiles with their descriptions")
    c = command("validate", "check a profile without running it")
    _profile_argument(c)
    _export_parser(command)
    _replay_parser(command)
    k = command("calibrate", "ground calibration of gyros and trackers from a recorded calibration maneuver")
    k.description = ("Reads only the telemetry (IMU pulls, the FSW's time tags, tracker messages); writes\n"
                     "calibration.json, fsw_params.toml (a profile's [fsw_params] block) and report.html.")
    k.add_argument("mcap", type=Path, help="a run recording (run.mcap) of a calibration maneuver")
    k.add_argument("--out", type=Path, required=True, help="output folder")
    k.add_argument("--tags", choices=("imu", "fsw", "pull"), default="imu",
                   help="IMU time tags: the ground's own fit of the IMU clock counter to MET (default, as the "
                        "paper's ground did), the FSW's (FSW_SAMPLE), or the MET of the pull (Build 4.7's)")
    k.add_argument("--no-offset", action="store_true",
                   help="do not estimate the tracker-to-IMU time offset (the tracker latency left uncorrected)")
    k.add_argument("--compare", type=Path, nargs="*", default=[], metavar="MCAP",
                   help="other maneuver sets whose posterior sigmas the report shows beside")
    return parser


def _export_parser(command) -> None:
    e = command("export", "write a run's bus frames (both directions) to a python-can log")
    e.description = ("Every frame that crossed the bus, through python-can's writers (docs/RECORDING.md).\n"
                     "Timestamps: MESSENGER's launch (2004-08-03 06:15:56 UTC) + MET, s since the Unix epoch.\n"
                     "Channel 0 (can0); downlink Tx, uplink Rx; frames dropped by fault injection left out.\n"
                     "Serial runs: each frame as its message's CAN FD frame (ICD id), or an error frame if it\n"
                     "does not check.")
    e.add_argument("mcap", type=Path, help="a run recording (run.mcap)")
    e.add_argument("--format", choices=("blf", "asc", "csv", "candump"), required=True,
                   help="Vector BLF, Vector ASC, python-can CSV (no direction or FD flags), candump -L .log")
    e.add_argument("--out", type=Path, required=True, help="the log file to write")


def _replay_parser(command) -> None:
    y = command("replay", "play a recorded run's downlink into an FSW, scored against the recorded truth")
    y.description = ("The recorded downlink, faults included, byte for byte, over the recording's link framing\n"
                     "(serial pty, or CAN FD / classic CAN on the private udp_multicast bus), virtual clock;\n"
                     "writes run.mcap, summary.json, junit.xml and report.html.")
    y.add_argument("mcap", type=Path, help="a run recording (run.mcap)")
    _fsw_arguments(y)
    y.add_argument("--out", type=Path, required=True, help="output folder")
    y.add_argument("--no-progress", action="store_true",
                   help="no progress bar (away from a terminal: no progress line a minute)")
    y.add_argument("--no-figures", action="store_true", help="report.html without plots")


def _montecarlo_parser(command) -> None:
    m = command("montecarlo", "run a profile over N seeds (devices from its [dispersions]) and report the ensemble")
    _profile_argument(m)
    _fsw_arguments(m)
    m.add_argument("--seeds", type=_count, required=True, help="number of seeds")
    m.add_argument("--seed", "--first-seed", dest="first_seed", type=int, default=1,
                   help="the first seed (default 1); the runs take SEED .. SEED+N-1")
    m.add_argument("--jobs", type=_count, default=2,
                   help="worker processes of the embedded Dask cluster: runs at a time (default 2)")
    m.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="run the seeds on this Dask cluster instead (its workers need the bench installed)")
    _run_arguments(m, "out/montecarlo-<profile name>")


def _profile_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("profile", type=Path, help="a profile TOML file, or the name of a shipped profile (hil profiles)")


def _fsw_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fsw", default="build49", help="build47 | build49 | ours | external (default build49)")
    p.add_argument("--fsw-cmd", help='your FSW\'s command line instead; "{serial_url}" names its port')


def _run_arguments(p: argparse.ArgumentParser, default_out: str) -> None:
    """What every running command shares: link, clock, duration, output."""
    p.add_argument("--link", choices=("serial", "can"), default="serial", help="default serial (a pty pair)")
    p.add_argument("--classic-can", action="store_true", help="8-byte CAN frames with segmentation (default CAN FD)")
    p.add_argument("--clock", choices=("virtual", "realtime"), default="virtual",
                   help="virtual: lockstep, as fast as both sides go (default); realtime: paced to the wall clock")
    p.add_argument("--duration", type=_duration, help="seconds of MET per run (default: the profile's)")
    p.add_argument("--out", type=Path, help=f"output folder (default {default_out})")
    p.add_argument("--serial-url", help="pyserial URL for the harness end instead of a pty pair")
    p.add_argument("--fsw-serial-url", default="", help="the FSW's end of --serial-url")
    p.add_argument("--can-interface", help="python-can interface (overrides CAN_INTERFACE/config)")
    p.add_argument("--can-channel", help="python-can channel (overrides CAN_CHANNEL/config)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar (away from a terminal: no progress line a minute)")
    p.add_argument("--no-figures", action="store_true",
                   help="report.html without plots (a few seconds less per run; metrics and verdicts unchanged)")


def _version() -> str:
    try:
        return importlib.metadata.version("messenger-hil")
    except importlib.metadata.PackageNotFoundError:
        return "(not installed)"


def _count(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return value


def _duration(text: str) -> float:
    """Seconds of MET: at least one major frame."""
    value = float(text)
    if not (value >= 1.0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds >= 1, got {text}")
    return value


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = _parser().parse_args(argv)        # bad arguments: argparse exits 2
    if args.command == "run":
        return _run(args, argv)
    if args.command == "replay":
        return _replay(args, argv)
    return {"montecarlo": _montecarlo, "recover": _recover, "report": _report, "profiles": _profiles,
            "validate": _validate, "export": _export, "calibrate": _calibrate}[args.command](args)


def _calibrate(args: argparse.Namespace) -> int:
    from ground.calibration.command import run_calibrate
    return run_calibrate(args.mcap, args.out, args.tags, args.compare, estimate_offset=not args.no_offset)


def _profiles(_args: argparse.Namespace) -> int:
    for name, path in sorted(shipped_profiles().items()):
        try:
            description = load_profile(path).run.description
        except ProfileError as err:
            description = f"(cannot be loaded: {err})"
        print(f"{name:28s} {description}")
    return EXIT_PASS


def _validate(args: argparse.Namespace) -> int:
    try:
        profile = load_profile(args.profile)
    except ProfileError as err:
        print(f"hil: bad profile: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"hil: {profile.path}: valid ({profile.run.name}: {profile.run.duration_s:g} s of MET, "
          f"{len(profile.criteria)} criteria)")
    return EXIT_PASS


def _profile_and_fsw(args: argparse.Namespace):
    """The profile, or None after explaining why the profile or --fsw is bad."""
    try:
        profile = load_profile(args.profile)
    except ProfileError as err:
        print(f"hil: bad profile: {err}", file=sys.stderr)
        return None
    if (problem := _fsw_problem(args)) is None and (why := profile.too_short(args.duration)) is not None:
        problem = f"--duration {args.duration:g}: {why}"
    if problem is not None:
        print(f"hil: {problem}", file=sys.stderr)
        return None
    return profile


def _fsw_problem(args: argparse.Namespace) -> str | None:
    if args.fsw_cmd is not None and not args.fsw_cmd.strip():
        return "--fsw-cmd is empty: give the FSW's command line, or leave it out for --fsw"
    if args.fsw not in (*BUILTIN_FSWS, EXTERNAL) and not args.fsw_cmd:
        return f"--fsw {args.fsw!r}: expected build47, build49, ours or external (or give --fsw-cmd)"
    return None


def _private_netns(argv: list[str], needed: bool, what: str) -> int | None:
    """Over udp_multicast: re-execute this command inside a private namespace (its exit code), or,
    already inside, prepare it (None). None also when no namespace is needed."""
    try:
        if needed:
            if os.environ.get(netns.NETNS_ENV) != "1":
                return netns.reexec_in_private_netns(argv)   # this same command, inside
            netns.prepare_loopback_multicast()
    except netns.NetnsError as err:
        print(f"hil: {what} broke: {err}", file=sys.stderr)
        return EXIT_BROKEN
    return None


def _run(args: argparse.Namespace, argv: list[str]) -> int:
    profile = _profile_and_fsw(args)
    if profile is None:
        return EXIT_BAD_INPUT
    if (problem := _link_problem(args)) is not None:
        print(f"hil: {problem}", file=sys.stderr)
        return EXIT_BAD_INPUT
    out_dir = args.out or Path("out") / profile.run.name
    if (problem := _unwritable(out_dir)) is not None:
        print(f"hil: cannot write the output folder {out_dir}: {problem}", file=sys.stderr)
        return EXIT_BAD_INPUT
    needed = args.link == "can" and can_needs_private_netns(args.can_interface)
    if (code := _private_netns(argv, needed, "run")) is not None:
        return code
    from harness.runner import RunOptions, run   # the heavy imports only once the input is good
    options = RunOptions(
        fsw=args.fsw_cmd or args.fsw, link=args.link, framing=_framing(args), clock=args.clock,
        seed=args.seed, duration=args.duration, out_dir=out_dir,
        serial_url=args.serial_url, fsw_serial_url=args.fsw_serial_url, can_interface=args.can_interface,
        can_channel=args.can_channel, progress=not args.no_progress, tap=args.tap, figures=not args.no_figures)
    try:
        result = run(profile, options)
    except ValueError as err:             # includes icd.transport.LinkConfigError
        print(f"hil: bad link or FSW configuration: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (OSError, netns.NetnsError, can.CanError, serial.SerialException) as err:
        print(f"hil: run broke: cannot open the link: {err}", file=sys.stderr)
        return EXIT_BROKEN
    return _conclude(result.summary, result.exit_code, result.broken_detail, result.outputs)


def _link_problem(args: argparse.Namespace) -> str | None:
    if args.serial_url and args.link != "serial":
        return "--serial-url needs --link serial"
    if args.classic_can and args.link != "can":
        return "--classic-can needs --link can"
    if getattr(args, "tap", None) and args.link != "can":
        return "--tap needs --link can (a serial run's frames: hil export)"
    return None


def _framing(args: argparse.Namespace) -> str | None:
    return None if args.link != "can" else ("can" if args.classic_can else "canfd")


def _passed_link_arguments(args: argparse.Namespace) -> list[str]:
    """The link options given, as `hil run` arguments (each Monte Carlo run gets them)."""
    out = []
    for option in ("serial_url", "fsw_serial_url", "can_interface", "can_channel"):
        if getattr(args, option):
            out += ["--" + option.replace("_", "-"), getattr(args, option)]
    return out


def _unwritable(folder: Path) -> str | None:
    """Why files cannot be created in folder (made if missing), or None."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".hil-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        return err.strerror or str(err)
    return None


def _montecarlo(args: argparse.Namespace) -> int:
    profile = _profile_and_fsw(args)
    if profile is None:
        return EXIT_BAD_INPUT
    if (problem := _link_problem(args)) is not None or (args.serial_url and args.jobs > 1
                                                        and (problem := "--serial-url is one port: give --jobs 1")):
        print(f"hil: {problem}", file=sys.stderr)
        return EXIT_BAD_INPUT
    from harness.montecarlo import MonteCarloOptions, montecarlo
    options = MonteCarloOptions(
        profile_path=args.profile, out_dir=args.out or Path("out") / f"montecarlo-{profile.run.name}",
        fsw=args.fsw, fsw_cmd=args.fsw_cmd, seeds=args.seeds, first_seed=args.first_seed, jobs=args.jobs,
        link=args.link, classic_can=args.classic_can, clock=args.clock, duration=args.duration,
        progress=not args.no_progress, extra_args=_passed_link_arguments(args), scheduler=args.scheduler,
        figures=not args.no_figures)
    from harness.campaign import CampaignError
    try:
        ensemble, outputs = montecarlo(profile, options)
    except CampaignError as err:
        print(f"hil: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("hil: Monte Carlo interrupted (hil montecarlo with the same --out resumes it)", file=sys.stderr)
        return EXIT_BROKEN
    for c in ensemble.criteria:
        print(f"hil: {c['passed_runs']}/{c['runs']} runs passed {c['name']}")
    for r in ensemble.runs:
        if r["broken"]:
            print(f"hil: seed {r['seed']} broke (exit {r['exit_code']}): see {r['out_dir']}/hil.log")
    nees = ensemble.consistency.get("nees", {})
    if nees.get("samples"):
        print(f"hil: ensemble NEES {nees['mean']:.3f} in [{nees['run_bound_low']:.3f}, "
              f"{nees['run_bound_high']:.3f}] ({nees['runs']} runs): {'inside' if nees['mean_in_run_bounds'] else 'OUTSIDE'}")
    for name, path in outputs.items():
        print(f"hil: {name}: {path}")
    return ensemble.exit_code


def _recover(args: argparse.Namespace) -> int:
    from harness.recording.recover import recover
    out = args.out or args.mcap.with_suffix(".recovered.mcap")
    try:
        done = recover(args.mcap, out)
    except (OSError, ValueError) as err:
        print(f"hil: cannot recover {args.mcap}: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    state = "was already complete" if done.was_complete else "was cut short"
    print(f"hil: {args.mcap} {state}: {done.messages} messages written to {done.path} (hil report reads it)")
    return EXIT_PASS


def _export(args: argparse.Namespace) -> int:
    from harness.export import ExportError, export_run
    if (problem := _unwritable(args.out.parent)) is not None:
        print(f"hil: cannot write {args.out}: {problem}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        done = export_run(args.mcap, args.out, args.format)
    except (ExportError, OSError) as err:
        print(f"hil: cannot export {args.mcap}: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    cut = "" if done.complete else " (the recording was cut short: what it holds)"
    print(f"hil: {done.frames} frames written to {args.out}{cut}: {done.downlink} downlink (Tx), {done.uplink} "
          f"uplink (Rx), {done.error_frames} error frames, {done.dropped} dropped by fault injection not written")
    return EXIT_PASS


def _replay(args: argparse.Namespace, argv: list[str]) -> int:
    from harness.recording import NotARunRecording, recorded_link
    if (problem := _fsw_problem(args)) is not None:
        print(f"hil: {problem}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        kind = recorded_link(args.mcap)
    except NotARunRecording as err:
        print(f"hil: cannot replay {args.mcap}: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if (problem := _unwritable(args.out)) is not None:
        print(f"hil: cannot write the output folder {args.out}: {problem}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if (code := _private_netns(argv, kind != "serial" and can_needs_private_netns(None), "replay")) is not None:
        return code
    from harness.replay import ReplayError, replay
    try:
        result = replay(args.mcap, args.fsw_cmd or args.fsw, args.out, progress=not args.no_progress,
                        figures=not args.no_figures)
    except (ProfileError, ReplayError) as err:
        print(f"hil: cannot replay {args.mcap}: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (OSError, netns.NetnsError, can.CanError, serial.SerialException) as err:
        print(f"hil: replay broke: cannot open the link: {err}", file=sys.stderr)
        return EXIT_BROKEN
    return _conclude(result.summary, result.exit_code, result.broken_detail, result.outputs)


def _report(args: argparse.Namespace) -> int:
    from harness.runner import rescore
    try:
        result = rescore(args.mcap, args.out, figures=not args.no_figures)
    except ProfileError as err:
        print(f"hil: bad profile in {args.mcap}: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (OSError, ValueError, KeyError) as err:
        print(f"hil: cannot read {args.mcap}: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return _conclude(result.summary, result.exit_code, result.broken_detail, result.outputs)


def _conclude(summary, exit_code: int, broken: str, outputs: dict[str, Path]) -> int:
    if exit_code == EXIT_BROKEN:
        print(f"hil: run broke: {broken}")
        if summary.broken and summary.broken not in broken:
            print(f"hil: {summary.broken}")
    for c in summary.criteria:
        if not c.passed:
            print(f"hil: FAILED {c.name}")
    if exit_code == 0:
        print("hil: PASSED every criterion")
    for note in summary.notes:
        print(f"hil: NOTE: {note}")
    for name, path in outputs.items():
        print(f"hil: {name}: {path}")
    return exit_code


if __name__ == "__main__":
    sys.exit(main())
