"""CPU cost of the FSW builds per simulated second, in process: link decode, IMU processing,
attitude task, encode (ms of CPU per simulated second).

Feeds each build the downlink of a scenario (message bytes by CAN id, bus order, SYNC per second)
through its runtime's message handling, with a sink for the uplink, and times each stage with
the thread's CPU clock (exclusive of the stages nested in it); "total" is a second, untimed run.
--baseline also runs the same inputs through the code at /work/baseline (the pre-change commit,
old FlightSoftware API) in a subprocess, so the two are measured side by side in one run.
Prints figures, asserts nothing. Usage:
    python bench/fsw_cost.py [--seconds 600] [--profiles paper_burst ea_spin] [--baseline [PATH]]
"""
from __future__ import annotations

import argparse
import functools
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


ROOT = Path(__file__).resolve().parent.parent
BUILDS = ("build47", "build49", "ours")
STAGES = ("link decode", "IMU", "attitude", "encode")


def downlink(profile: str, seconds: int) -> dict:
    """Per second: CAN ids and message bytes in bus order, SYNC last (the current scenario)."""
    from harness.profile import load_profile
    from harness.scenario import Scenario
    from icd.bulk import encode_records
    from icd.messages import ImuPull, Sync
    ids, datas, second_of = [], [], []
    prof = load_profile(ROOT / "profiles" / f"{profile}.toml")
    for k, frame in enumerate(Scenario(prof).major_frames(seconds)):
        is_tracker, rows = frame.bus_order()
        pulls, trackers = encode_records(frame.pulls), encode_records(frame.trackers)
        for trk, row in zip(is_tracker.tolist(), rows.tolist()):
            ids.append(int(frame.tracker_ids[row]) if trk else ImuPull.CAN_ID)
            datas.append(trackers[row] if trk else pulls[row])
        ids.append(Sync.CAN_ID)
        datas.append(Sync(frame.second).encode())
        second_of += [k] * (len(rows) + 1)
    return {"ids": ids, "datas": datas, "second": second_of, "params": prof.fsw_params}


class Clock:
    """Exclusive CPU time per label: a stage's time excludes the stages called inside it."""

    def __init__(self) -> None:
        self.spent: dict[str, float] = {}
        self._stack: list[list[float]] = []
        self._patched: list[tuple] = []

    def restore(self) -> None:
        for owner, name, inner in reversed(self._patched):
            setattr(owner, name, inner)

    def wrap(self, owner, name: str, label: str) -> None:
        inner = owner.__dict__[name]
        self._patched.append((owner, name, inner))
        inner = getattr(owner, name)

        @functools.wraps(inner)
        def timed(*args, **kwargs):
            self._stack.append([0.0])
            start = time.thread_time()
            try:
                return inner(*args, **kwargs)
            finally:
                elapsed = time.thread_time() - start
                nested = self._stack.pop()[0]
                self.spent[label] = self.spent.get(label, 0.0) + elapsed - nested
                if self._stack:
                    self._stack[-1][0] += elapsed
        setattr(owner, name, timed)


class Sink:
    corrupted = 0

    def send_many(self, can_ids, messages) -> None:
        pass

    def send(self, msg, can_id=None) -> None:       # the baseline runtime sends message objects
        msg.encode()


def make(build: str, params: dict):
    from fsw_under_test import build47, build49, ours
    from fsw_under_test.attitude_task import AttitudeTask
    if build == "build47":
        return build47.from_params(params)
    if build == "build49":
        return build49.from_params(params)
    return ours.Ours(ours.config_from_params(params), AttitudeTask.build49(params))


def replay(data: dict, build: str, timed: bool) -> tuple[float, dict[str, float]]:
    """(CPU s of the whole replay, exclusive CPU s per stage when timed)."""
    from fsw_under_test.attitude_task import AttitudeTask
    from fsw_under_test.runtime import Runtime
    from icd.messages import message_types_by_id
    fsw, clock = make(build, data["params"]), Clock()
    runtime = Runtime(fsw, Sink())
    new_api = hasattr(Runtime, "handle_many")
    if timed and new_api:
        clock.wrap(type(fsw), "on_second", "IMU")
        clock.wrap(AttitudeTask, "step", "attitude")
        clock.wrap(Runtime, "_publish", "encode")
    elif timed:
        for name in ("on_pull", "end_of_second"):
            clock.wrap(type(fsw), name, "IMU")
        for name in ("on_tracker", "add_sample", "end_of_second"):
            clock.wrap(AttitudeTask, name, "attitude")
        clock.wrap(Sink, "send", "encode")
    seconds = [[] for _ in range(data["second"][-1] + 1)]
    for can_id, msg, k in zip(data["ids"], data["datas"], data["second"]):
        seconds[k].append((can_id, msg))
    types = message_types_by_id()
    start = time.thread_time()
    for chunk in seconds:
        if new_api:
            runtime.handle_many(chunk)
        else:                                      # what its serve() did: decode, then handle each
            for can_id, msg in [(i, types[i].decode(m)) for i, m in chunk]:
                runtime.handle(can_id, msg)
    total = time.thread_time() - start
    clock.restore()
    if timed:                                      # the rest of the loop is the link decode
        clock.spent["link decode"] = total - sum(clock.spent.values())
    return total, clock.spent


def measure(data: dict, build: str) -> dict:
    total, _ = replay(data, build, timed=False)   # first: the timed run patches the classes
    _, stages = replay(data, build, timed=True)
    return {"stages": stages, "total": total}


def worker(path: str, builds: list[str]) -> None:
    """Subprocess entry: sys.path already starts at the code under test; results as JSON."""
    with open(path) as f:
        data = json.load(f)
    data["datas"] = [bytes.fromhex(m) for m in data["datas"]]
    print(json.dumps({build: measure(data, build) for build in builds}))


def run_code(root: Path, data: dict, builds: list[str]) -> dict:
    """Measure the code at root in a fresh interpreter (its own fsw_under_test and icd)."""
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
        json.dump({**data, "datas": [m.hex() for m in data["datas"]]}, f)
    code = (f"import sys; sys.path.insert(0, {str(root)!r}); sys.path.insert(1, {str(ROOT / 'bench')!r}); "
            f"import fsw_cost; fsw_cost.worker({f.name!r}, {builds!r})")
    done = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, check=True)
    Path(f.name).unlink()
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=int, default=600)
    parser.add_argument("--profiles", nargs="+", default=["paper_burst", "ea_spin"])
    parser.add_argument("--builds", nargs="+", default=list(BUILDS))
    parser.add_argument("--baseline", nargs="?", const="/work/baseline", default=None,
                        help="also measure the code at this path (default /work/baseline)")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT))
    for profile in args.profiles:
        data = downlink(profile, args.seconds)
        codes = {"this": run_code(ROOT, data, args.builds)}
        if args.baseline:
            codes["baseline"] = run_code(Path(args.baseline), data, args.builds)
        print(f"\nFSW CPU, ms per simulated second, {args.seconds} s of {profile} (in process, no framing)")
        print(f"  {'build':8s} {'code':9s}" + "".join(f"{s:>13s}" for s in STAGES) + f"{'sum':>9s}{'total':>9s}")
        for build in args.builds:
            for name, result in codes.items():
                r = result[build]
                stages = [1e3 * r["stages"].get(s, 0.0) / args.seconds for s in STAGES]
                print(f"  {build:8s} {name:9s}" + "".join(f"{v:13.3f}" for v in stages)
                      + f"{sum(stages):9.3f}{1e3 * r['total'] / args.seconds:9.3f}")
            if "baseline" in codes:
                ratio = codes["baseline"][build]["total"] / codes["this"][build]["total"]
                print(f"  {build:8s} {'ratio':9s} baseline / this, total: {ratio:.1f}x")


if __name__ == "__main__":
    main()
