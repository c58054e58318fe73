"""The `hil` command: `hil run PROFILE ...` runs a test, `hil report RUN.mcap` rescores a recorded one,
`hil recover RUN.mcap` finishes a recording whose harness was killed, `hil montecarlo PROFILE
--seeds N ...` runs a profile over N seeds and reports the ensemble, `hil export RUN.mcap --format F
--out FILE` writes its bus frames to a python-can log, `hil replay RUN.mcap --fsw ... --out DIR` plays
its downlink into an FSW and scores that FSW against the recorded truth.

Exit status: 0 every criterion passed, 1 a criterion failed, 2 bad profile or arguments,
3 the run itself broke (FSW crash, dead link, interrupted, no private network namespace).
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

import can
import serial

from harness import netns
from harness.links import can_needs_private_netns
from harness.profile import ProfileError, load_profile

EXIT_PASS, EXIT_BAD_INPUT, EXIT_BROKEN = 0, 2, 3


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hil", description="IMU interface timing HIL bench")
    sub = parser.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a profile against an FSW")
    r.add_argument("profile", type=Path, help="a profile TOML file, or the name of a shipped profile (paper_burst)")
    r.add_argument("--fsw", default="build49",
                   help="build47 | build49 | ours | external (default build49)")
    r.add_argument("--fsw-cmd", help='custom FSW command line; "{serial_url}" names its port')
    r.add_argument("--link", choices=("serial", "can"), default="serial")
    r.add_argument("--classic-can", action="store_true", help="8-byte CAN frames with segmentation")
    r.add_argument("--clock", choices=("virtual", "realtime"), default="virtual")
    r.add_argument("--seed", type=int, help="default: the profile's")
    r.add_argument("--duration", type=_duration, help="seconds of MET (default: the profile's)")
    r.add_argument("--out", type=Path, help="output directory (default out/<profile name>)")
    r.add_argument("--serial-url", help="pyserial URL for the harness end instead of a pty pair")
    r.add_argument("--fsw-serial-url", default="", help="the FSW's end of --serial-url")
    r.add_argument("--can-interface", help="python-can interface (overrides CAN_INTERFACE/config)")
    r.add_argument("--can-channel", help="python-can channel (overrides CAN_CHANNEL/config)")
    r.add_argument("--no-progress", action="store_true")
    p = sub.add_parser("report", help="rescore a recorded run")
    p.add_argument("mcap", type=Path)
    p.add_argument("--out", type=Path, required=True)
    v = sub.add_parser("recover", help="finish a recording cut short (harness killed) so standard readers open it")
    v.add_argument("mcap", type=Path)
    v.add_argument("--out", type=Path, help="the finished copy (default RUN.recovered.mcap beside it)")
    _montecarlo_parser(sub)
    _export_parser(sub)
    _replay_parser(sub)
    return parser


def _replay_parser(sub) -> None:
    y = sub.add_parser("replay", help="play a recorded run's downlink into an FSW, scored against the recorded truth",
                       description="The recorded frames, faults included, over the recording's link framing "
                                   "(serial pty, or CAN FD / classic CAN on the private udp_multicast bus), "
                                   "virtual clock; writes run.mcap, summary.json, junit.xml, report.html.")
    y.add_argument("mcap", type=Path, help="a run recording (run.mcap)")
    y.add_argument("--fsw", default="build49", help="build47 | build49 | ours | external (default build49)")
    y.add_argument("--fsw-cmd", help='custom FSW command line; "{serial_url}" names its port')
    y.add_argument("--out", type=Path, required=True, help="output directory")
    y.add_argument("--no-progress", action="store_true")


def _export_parser(sub) -> None:
    e = sub.add_parser("export", help="write a run's bus frames (both directions) to a python-can log",
                       description="Every frame that crossed the bus, through python-can's writers. Timestamps: "
                                   "MESSENGER's launch (2004-08-03 06:15:56 UTC) + MET, s since the Unix epoch; "
                                   "channel 0 (can0); downlink Tx, uplink Rx; serial frames as their CAN FD frames "
                                   "(ICD ids), frames that do not check as error frames (docs/RECORDING.md).")
    e.add_argument("mcap", type=Path, help="a run recording (run.mcap)")
    e.add_argument("--format", choices=("blf", "asc", "csv", "candump"), required=True,
                   help="Vector BLF, Vector ASC, python-can CSV (no direction or FD flags), candump -L .log")
    e.add_argument("--out", type=Path, required=True, help="the log file to write")


def _montecarlo_parser(sub) -> None:
    m = sub.add_parser("montecarlo", help="run a profile over N seeds (devices from its [dispersions])")
    m.add_argument("profile", type=Path, help="a profile TOML file, or the name of a shipped profile")
    m.add_argument("--fsw", default="build49", help="build47 | build49 | ours | external (default build49)")
    m.add_argument("--fsw-cmd", help='custom FSW command line; "{serial_url}" names its port')
    m.add_argument("--seeds", type=_count, required=True, help="number of seeds")
    m.add_argument("--first-seed", type=int, default=1)
    m.add_argument("--jobs", type=_count, default=2, help="runs at a time (default 2)")
    m.add_argument("--link", choices=("serial", "can"), default="serial")
    m.add_argument("--classic-can", action="store_true")
    m.add_argument("--clock", choices=("virtual", "realtime"), default="virtual")
    m.add_argument("--duration", type=_duration, help="seconds of MET per run (default: the profile's)")
    m.add_argument("--out", type=Path, help="output directory (default out/montecarlo-<profile name>)")
    m.add_argument("--no-progress", action="store_true")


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
    if args.command == "montecarlo":
        return _montecarlo(args)
    if args.command == "recover":
        return _recover(args)
    if args.command == "export":
        return _export(args)
    if args.command == "replay":
        return _replay(args, argv)
    return _report(args)


def _profile_and_fsw(args: argparse.Namespace):
    """The profile, or None after explaining why the profile or --fsw is bad."""
    try:
        profile = load_profile(args.profile)
    except ProfileError as err:
        print(f"hil: bad profile: {err}", file=sys.stderr)
        return None
    if args.fsw_cmd is not None and not args.fsw_cmd.strip():
        print("hil: --fsw-cmd is empty: give the FSW's command line, or leave it out for --fsw", file=sys.stderr)
        return None
    if args.fsw not in ("build47", "build49", "ours", "external") and not args.fsw_cmd:
        print(f"hil: --fsw {args.fsw!r}: expected build47, build49, ours or external (or give --fsw-cmd)",
              file=sys.stderr)
        return None
    return profile


def _run(args: argparse.Namespace, argv: list[str]) -> int:
    profile = _profile_and_fsw(args)
    if profile is None:
        return EXIT_BAD_INPUT
    if args.serial_url and args.link != "serial":
        print("hil: --serial-url needs --link serial", file=sys.stderr)
        return EXIT_BAD_INPUT
    out_dir = args.out or Path("out") / profile.run.name
    if (problem := _unwritable(out_dir)) is not None:
        print(f"hil: cannot write the output folder {out_dir}: {problem}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        if args.link == "can" and can_needs_private_netns(args.can_interface):
            if os.environ.get(netns.NETNS_ENV) != "1":
                return netns.reexec_in_private_netns(argv)   # this same command, inside
            netns.prepare_loopback_multicast()
    except netns.NetnsError as err:
        print(f"hil: run broke: {err}", file=sys.stderr)
        return EXIT_BROKEN
    from harness.runner import RunOptions, run   # the heavy imports only once the input is good
    options = RunOptions(
        fsw=args.fsw_cmd or args.fsw, link=args.link, can_fd=not args.classic_can, clock=args.clock,
        seed=args.seed, duration=args.duration, out_dir=out_dir,
        serial_url=args.serial_url, fsw_serial_url=args.fsw_serial_url, can_interface=args.can_interface,
        can_channel=args.can_channel, progress=not args.no_progress)
    try:
        result = run(profile, options)
    except ValueError as err:             # includes icd.transport.LinkConfigError
        print(f"hil: bad link or FSW configuration: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (OSError, netns.NetnsError, can.CanError, serial.SerialException) as err:
        print(f"hil: run broke: cannot open the link: {err}", file=sys.stderr)
        return EXIT_BROKEN
    return _conclude(result.summary, result.exit_code, result.broken_detail, result.outputs)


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
    from harness.montecarlo import MonteCarloOptions, montecarlo
    options = MonteCarloOptions(
        profile_path=args.profile, out_dir=args.out or Path("out") / f"montecarlo-{profile.run.name}",
        fsw=args.fsw, fsw_cmd=args.fsw_cmd, seeds=args.seeds, first_seed=args.first_seed, jobs=args.jobs,
        link=args.link, classic_can=args.classic_can, clock=args.clock, duration=args.duration,
        progress=not args.no_progress)
    try:
        ensemble, outputs = montecarlo(profile, options)
    except KeyboardInterrupt:
        print("hil: Monte Carlo interrupted", file=sys.stderr)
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
    if (args.fsw_cmd is not None and not args.fsw_cmd.strip()) or \
            (args.fsw not in ("build47", "build49", "ours", "external") and not args.fsw_cmd):
        print(f"hil: --fsw {args.fsw!r} / --fsw-cmd: expected build47, build49, ours or external, or a command line",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        kind = recorded_link(args.mcap)
    except NotARunRecording as err:
        print(f"hil: cannot replay {args.mcap}: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if (problem := _unwritable(args.out)) is not None:
        print(f"hil: cannot write the output folder {args.out}: {problem}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        if kind != "serial" and can_needs_private_netns(None):
            if os.environ.get(netns.NETNS_ENV) != "1":
                return netns.reexec_in_private_netns(argv)   # this same command, inside
            netns.prepare_loopback_multicast()
    except netns.NetnsError as err:
        print(f"hil: replay broke: {err}", file=sys.stderr)
        return EXIT_BROKEN
    from harness.replay import ReplayError, replay
    try:
        result = replay(args.mcap, args.fsw_cmd or args.fsw, args.out, progress=not args.no_progress)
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
        result = rescore(args.mcap, args.out)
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
    for c in summary.criteria:
        if not c.passed:
            print(f"hil: FAILED {c.name}")
    if exit_code == 0:
        print("hil: PASSED every criterion")
    for name, path in outputs.items():
        print(f"hil: {name}: {path}")
    return exit_code


if __name__ == "__main__":
    sys.exit(main())
