"""CPU per simulated second of the serial link's framing and I/O, on each side (ms of CPU per s).

    python bench/link_cost.py [--seconds 1000] [--profile paper_burst] [--window 4] [--repeat 3]

1. In process, on a scenario's real downlink and a canned uplink of the same shape
   (100 FSW_SAMPLE, FSW_SECOND, FSW_ATTITUDE, FSW_ATT_COV, ACK per second): the harness's encode of
   the downlink and decode of the uplink (split into frames, as harness.link_session does), the
   FSW's decode of the downlink (one read) and encode of its uplink.
2. Over a pty, two processes: this one plays the harness's link part (virtual clock, `window`
   seconds in flight, non-blocking writes, frame split + feed_indexed, ACK counting); the child
   is `fsw_under_test.runtime.serve` around a stub FSW with a canned report, so its CPU is the
   runtime's link path alone (decode, bookkeeping, publish, reads and writes).
Each figure is the best of several runs (the machine may be shared). Prints figures; asserts nothing.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from fsw_under_test.runtime import FlightSoftware, SecondReport, serve  # noqa: E402
from icd.bulk import crc_fill, empty, encode_records  # noqa: E402
from icd.framing import SERIAL_DELIMITER, make_framing  # noqa: E402
from icd.messages import (Ack, FswAttitude, FswAttitudeCov, FswSample, FswSecond, Stop, Sync,  # noqa: E402
                          message_types_by_id)
from icd.transport import Endpoint, SerialTransport, open_pty_pair  # noqa: E402


class StubFsw(FlightSoftware):
    """Answers every second with 100 samples and the attitude task's two messages: no algorithm."""
    name = "link-cost-stub"

    def __init__(self) -> None:
        self._samples = empty(FswSample, 100)
        self._samples["flags"], self._samples["time_tag"], self._samples["rate"] = 0x31, 1.5, 1e-3
        self._attitude = FswAttitude(0, 7, 0, 1, 0, 0.0, (0, 0, 0, 1 << 30), (0.0,) * 3, (0.0,) * 3)
        self._cov = FswAttitudeCov(0, (1e-9,) * 6, (0.0,) * 3, 1.0, (0.0,) * 3)

    def on_second(self, second, pulls, trackers, tracker_names) -> SecondReport:
        samples = self._samples[:len(pulls)].copy()
        samples["pull_seq"] = pulls["pull_seq"]
        return SecondReport(samples, 100, 1, 0, 0, 0, extra=[self._attitude, self._cov])


def downlink(profile: str, seconds: int) -> list[tuple[list[int], list[bytes]]]:
    """Per second: the scenario's downlink (ids, messages) with its Sync last."""
    from harness.profile import load_profile
    from harness.scenario import Scenario
    out = []
    for frame in Scenario(load_profile(ROOT / "profiles" / f"{profile}.toml")).major_frames(seconds):
        ids, messages, _ = frame.downlink()
        out.append((ids + [Sync.CAN_ID], messages + [Sync(frame.second).encode()]))
    return out


def uplink(second: int) -> tuple[list[int], list[bytes]]:
    """A canned uplink of the FSW's shape for one second."""
    stub = StubFsw()
    samples = stub._samples.copy()
    samples["pull_seq"] = np.arange(100) + 100 * second
    tail = [FswSecond(second, 100, 1, 0, 0, 0, 0, 0, 0.0, 0.0), stub._attitude, stub._cov, Ack(second)]
    crc_fill(samples)
    return ([FswSample.CAN_ID] * 100 + [m.CAN_ID for m in tail],
            encode_records(samples) + [m.encode() for m in tail])


def split_frames(partial: bytes, data: bytes) -> tuple[bytes, list[bytes]]:
    """harness.link_session's split of a read into whole frames (each with its delimiter)."""
    *frames, partial = (partial + data).split(SERIAL_DELIMITER)
    return partial, [f + SERIAL_DELIMITER for f in frames]


def per_second_ms(fn, n: int) -> float:
    start = time.process_time()
    fn()
    return (time.process_time() - start) / n * 1e3


def framing_costs(down: list, repeat: int = 5) -> dict[str, float]:
    """ms of CPU per simulated second of each framing step, best of `repeat`."""
    framing = make_framing("serial")
    up = [uplink(k) for k in range(len(down))]
    down_wire = [b"".join(framing.encode_many(*d)[1]) for d in down]
    up_frames = [split_frames(b"", b"".join(framing.encode_many(*u)[1]))[1] for u in up]
    n = len(down)

    def decode(chunks: list, per_frame: bool):
        decoder = framing.decoder()
        for c in chunks:
            decoder.feed_indexed([-1] * len(c), c) if per_frame else decoder.feed_indexed([-1], [c])
    steps = {"harness encode (downlink)": lambda: [framing.encode_many(*d) for d in down],
             "harness decode (uplink, split frames)": lambda: decode(up_frames, True),
             "fsw decode (downlink, one read)": lambda: decode(down_wire, False),
             "fsw encode (uplink)": lambda: [framing.encode_many(*u) for u in up]}
    return {label: min(per_second_ms(fn, n) for _ in range(repeat)) for label, fn in steps.items()}


def proc_cpu_s(pid: int) -> float:
    ticks = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(ticks[11]) + int(ticks[12])) / os.sysconf("SC_CLK_TCK")


class HarnessSide:
    """The harness's link part of a virtual run: window seconds in flight, ACKs close them."""

    def __init__(self, endpoint: Endpoint, window: int) -> None:
        self.endpoint, self.window = endpoint, window
        self.acked: list[int] = []
        self._partial = b""
        self._ack = message_types_by_id()[Ack.CAN_ID]

    def pump(self, timeout: float) -> None:
        ids, datas = self.endpoint.transport.recv_many(timeout)
        if not datas:
            return
        self._partial, frames = split_frames(self._partial, b"".join(datas))
        for _, can_id, data in self.endpoint.decoder.feed_indexed([-1] * len(frames), frames):
            if can_id == Ack.CAN_ID:
                self.acked.append(self._ack.decode(data).second)

    def wait(self, done, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            if time.monotonic() > deadline:
                raise SystemExit("link-cost: the FSW side stopped answering")
            self.pump(0.5)

    def run(self, down: list) -> float:
        """Sends every second; returns this process's CPU seconds for it."""
        framing, transport = self.endpoint.framing, self.endpoint.transport
        start = time.process_time()
        for k, (ids, messages) in enumerate(down):
            self.wait(lambda: k - len(self.acked) < self.window)
            transport.send_many(*framing.encode_many(ids, messages)[:2])
        self.wait(lambda: len(self.acked) == len(down))
        return time.process_time() - start


def pair_costs(down: list, window: int) -> dict[str, float]:
    master, slave = open_pty_pair()
    harness = HarnessSide(Endpoint(SerialTransport(master, nonblocking=True), make_framing("serial")), window)
    env = {**os.environ, "HIL_LINK": "serial", "HIL_SERIAL_URL": slave, "PYTHONPATH": str(ROOT)}
    child = subprocess.Popen([sys.executable, __file__, "--fsw-peer"], env=env)
    harness.wait(lambda: len(harness.acked) >= 1)          # Ack(READY)
    harness.acked.clear()
    fsw0, wall0 = proc_cpu_s(child.pid), time.perf_counter()
    harness_s = harness.run(down)
    fsw_s, wall = proc_cpu_s(child.pid) - fsw0, time.perf_counter() - wall0
    harness.endpoint.send(Stop(len(down)))
    child.wait(20)
    harness.endpoint.close()
    n = len(down)
    return {"harness link CPU": harness_s / n * 1e3, "fsw runtime CPU (stub FSW)": fsw_s / n * 1e3,
            "wall": wall / n * 1e3}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=int, default=1000)
    parser.add_argument("--profile", default="paper_burst")
    parser.add_argument("--window", type=int, default=4, help="seconds in flight beyond the last ACK")
    parser.add_argument("--repeat", type=int, default=3, help="pty pair runs (the best of them is printed)")
    parser.add_argument("--fsw-peer", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.fsw_peer:
        sys.exit(serve(StubFsw()))
    down = downlink(args.profile, args.seconds)
    print(f"serial link, {args.profile}, {args.seconds} s: ms of CPU per simulated second")
    for label, ms in framing_costs(down).items():
        print(f"  in process  {label:40s} {ms:7.4f}")
    pairs = [pair_costs(down, args.window) for _ in range(args.repeat)]
    for label in pairs[0]:
        print(f"  pty pair    {label:40s} {min(p[label] for p in pairs):7.4f}")


if __name__ == "__main__":
    main()
