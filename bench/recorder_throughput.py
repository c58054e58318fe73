"""Recorder throughput: messages/s written (frames, decoded messages, truth rows) and loaded.

Run from the repo root: python bench/recorder_throughput.py [seconds]
A simulated second here is what a CAN FD run records: 100 IMU pulls (frame + decoded), 10
tracker messages (frame + decoded), 100 FSW samples (frame + decoded), one FSW second, and
the truth rows (100 pulls, ~100 IMU messages, 10 tracker, 10 attitude, 1 second).
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parents[1]), str(Path(__file__).resolve().parents[1] / "tests")]

from harness.recorder import RunRecorder  # noqa: E402
from harness.run_data import load_run  # noqa: E402
from icd.framing import Frame  # noqa: E402
from icd.messages import FswSample, FswSecond, ImuMessage, ImuPull, TrackerMessage  # noqa: E402
from synthetic_runs import START, Synthetic, _truth  # noqa: E402


def _bus_second(second: int) -> list[tuple[str, object, float]]:
    out = []
    for k in range(100):
        met = second + 0.01 * (k + 1)
        imu = ImuMessage(k % 256, 0xFF, 2, (k * 2500) % 65536, (k, 2, 3, 4), (5, 6, 7, 8)).encode()
        out.append(("/bus/imu_pull", ImuPull(second * 100 + k, met, imu), met))
        out.append(("/fsw/sample", FswSample(second * 100 + k, 0x31, 0, met - 0.005, 0.01, (0.0, 5e-4, 0.0)), met))
        if k % 10 == 0:
            out.append(("/bus/ast1", TrackerMessage(k, 1, met, (0, 0, 0, 1 << 30), (10, 10, 10)), met))
    out.append(("/fsw/second", FswSecond(second, 100, 0, 0, 0, 0, 0, 0, -50.0, 200.0), second + 1.0))
    return out


def main(seconds: int = 200) -> None:
    s = Synthetic(seconds=seconds)
    pos, met, idx = s.pulls()
    truths = [_truth(s, START + n, pos, met, idx) for n in range(seconds)]
    bus = [_bus_second(START + n) for n in range(seconds)]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        began = time.perf_counter()
        with RunRecorder(path, {"profile_text": "bench"}) as rec:
            for truth, events in zip(truths, bus):
                rec.truth(truth)
                for topic, message, at in events:
                    rec.frame("down", "canfd", Frame(message.CAN_ID, message.encode(), True), at, at, time.time())
                    rec.message(topic, message, at)
                rec.flush()
        wrote = time.perf_counter() - began
        began = time.perf_counter()
        run = load_run(path)
        loaded = time.perf_counter() - began
        n = sum(len(t) for t in run.tables.values())
        size = path.stat().st_size
    print(f"{seconds} simulated s, {n} messages, {size / 1e6:.1f} MB ({size / n:.0f} B/message)")
    print(f"written: {n / wrote:,.0f} messages/s ({seconds / wrote:.0f} simulated s per wall s)")
    print(f"loaded:  {n / loaded:,.0f} messages/s")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 200)
