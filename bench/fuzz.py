"""Fuzz every decoder (`make fuzz`): 10^6 cases each; crashes, misdecodes and peak memory.

    python bench/fuzz.py [--cases N] [--seed S] [--jobs J] [serial canfd can message ...]

Each decoder runs in a child process of its own (peak RSS from wait4). A case is a short burst
of traffic (1-4 messages of random ids, AST2 included, random contents with valid CRCs) encoded
by the framing, then one fault from the decoder's catalogue (or none), fed to one decoder kept
for the whole campaign, as on a link. The oracle is the messages actually encoded, in this case
and the one before (a frame may complete across two): a delivered message that is not one of
them is a misdecode. A crash is any exception out of a decoder (out of Message.decode: any but
CorruptMessage).

Faults are split by what the checks promise (docs/ICD.md 4.1-4.3). "Guaranteed": up to 3 bit
errors over id and message, a burst of up to 16 bits, relabelling to an id of the same size or
an unknown one, cut or padded frames, drops, repeats, swaps, header bits: these must give 0.
"Chance": random frames, a frame relabelled onto an id of another size, one classic-CAN segment
moved onto another id, and bytes inserted into or deleted from the serial stream: a 16-bit check
passes such data once in 65,536 (the serial frame's two CRCs and length, about 2^-32), so the
observed count is printed next to the expected one. Also printed: intact messages delivered (a
decoder that rejects everything would have no misdecodes either) and the peak size of the
decoder's own state (serial bytes kept without a delimiter; classic-CAN bytes in reassembly).
Prints figures; exits 1 on a crash or a guaranteed misdecode.
"""
from __future__ import annotations

import argparse
import binascii
import json
import os
import random
import subprocess
import sys
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from icd.framing import CANFD_LENGTHS, make_framing  # noqa: E402
from icd.messages import CorruptMessage, message_types_by_id  # noqa: E402

DECODERS = ("serial", "canfd", "can", "message")
TYPES = message_types_by_id()
SIZES = {can_id: cls.size() for can_id, cls in TYPES.items()}
IDS = sorted(SIZES)
P_CHANCE = {"serial": 2.0 ** -32, "canfd": 2.0 ** -16, "can": 2.0 ** -16, "message": 2.0 ** -16}


@dataclass
class Tally:
    decoder: str
    cases: int = 0
    frames: int = 0
    crashes: int = 0
    misdecodes: int = 0               # guaranteed faults: must be 0
    chance_faults: int = 0
    chance_misdecodes: int = 0
    intact: int = 0
    intact_delivered: int = 0
    state_peak_bytes: int = 0
    seconds: float = 0.0
    faults: dict[str, int] = field(default_factory=dict)
    examples: list[str] = field(default_factory=list)

    def bad(self, what: str) -> None:
        if len(self.examples) < 5:
            self.examples.append(what)


def message(rng: random.Random, can_id: int) -> bytes:
    body = rng.randbytes(SIZES[can_id] - 2)
    return body + binascii.crc_hqx(body, 0xFFFF).to_bytes(2, "little")


def traffic(rng: random.Random) -> list[tuple[int, bytes]]:
    return [(can_id, message(rng, can_id)) for can_id in rng.choices(IDS, k=rng.randint(1, 4))]


def flip(data: bytes, bits: list[int], lo: int = 0) -> bytes:
    out = bytearray(data)
    for bit in bits:
        out[lo + bit // 8] ^= 1 << (bit % 8)
    return bytes(out)


def burst(rng: random.Random, data: bytes, lo: int = 0) -> bytes:
    """A burst of 2-16 bits (first and last flipped) inside data[lo:]."""
    span = (len(data) - lo) * 8
    length = min(rng.randint(2, 16), span)
    if length < 2:
        return flip(data, [0], lo)
    pattern = rng.getrandbits(length) | 1 | 1 << (length - 1)
    start = rng.randrange(span - length + 1)
    return flip(data, [start + i for i in range(length) if pattern >> i & 1], lo)


def some_bits(rng: random.Random, span: int) -> list[int]:
    return rng.sample(range(span), min(rng.randint(1, 3), span))


# --- CAN FD ---------------------------------------------------------------------------------

CANFD_FAULTS = ("none", "flip", "burst", "id", "id+flip", "cut", "pad", "drop", "repeat", "swap", "random")


def canfd_fault(rng: random.Random, name: str, frames: list[list], touched: set[int]) -> bool:
    """Applies one fault to frames ([id, data, message index]), adding the messages it touches
    to `touched`; True if it is a chance fault."""
    k = rng.randrange(len(frames))
    can_id, data, owner = frames[k]
    touched.add(owner)
    if name in ("flip", "id+flip"):
        frames[k][1] = flip(data, some_bits(rng, len(data) * 8)[:1 if name == "id+flip" else 3])
    if name == "burst":
        frames[k][1] = burst(rng, data)
    if name in ("id", "id+flip"):
        target = can_id ^ 1 << rng.randrange(11)
        frames[k][0] = target
        return target in SIZES and SIZES[target] != SIZES[can_id] and len(frames[k][1]) >= SIZES[target]
    if name == "cut":
        frames[k][1] = data[:rng.randrange(len(data))] if data else data
    elif name == "pad":
        longer = [n for n in CANFD_LENGTHS if n > len(data)]
        if longer:
            frames[k][1] = data + rng.randbytes(rng.choice(longer) - len(data))
    elif name == "drop" and len(frames) > 1:
        del frames[k]
    elif name == "repeat":
        frames.insert(k, list(frames[k]))
    elif name == "swap" and k + 1 < len(frames):
        frames[k], frames[k + 1] = frames[k + 1], frames[k]
    elif name == "random":
        frames.insert(k, [rng.choice(IDS), rng.randbytes(rng.choice(CANFD_LENGTHS)), -1])
        return True
    return False


# --- classic CAN ----------------------------------------------------------------------------

CAN_FAULTS = ("none", "flip", "burst", "header", "id", "segment_id", "cut", "pad", "drop", "repeat",
              "repeat_transfer", "swap", "random")


def can_fault(rng: random.Random, name: str, frames: list[list], touched: set[int]) -> bool:
    k = rng.randrange(len(frames))
    can_id, data, owner = frames[k]
    touched.add(owner)
    if name == "swap" and k + 1 < len(frames):
        touched.add(frames[k + 1][2])
    if name == "flip":                         # up to 3 bits over one transfer's payload bytes
        mine = [j for j, f in enumerate(frames) if f[2] == owner]
        for bit in some_bits(rng, len(mine) * 56):
            j = mine[bit // 56]
            frames[j][1] = flip(frames[j][1], [bit % 56], 1)
    elif name == "burst":
        frames[k][1] = burst(rng, data, 1)
    elif name == "header":
        frames[k][1] = flip(data, [rng.randrange(8)])
    elif name == "id":                         # the whole transfer relabelled
        target = can_id ^ 1 << rng.randrange(11)
        for f in frames:
            if f[2] == owner:
                f[0] = target
        return target in SIZES and SIZES[target] != SIZES[can_id]
    elif name == "segment_id":
        frames[k][0] = target = can_id ^ 1 << rng.randrange(11)
        return target in SIZES
    elif name == "cut":
        frames[k][1] = data[:rng.randrange(8)]
    elif name == "pad":
        frames[k][1] = data + rng.randbytes(rng.randint(1, 8))
    elif name == "drop" and len(frames) > 1:
        del frames[k]
    elif name == "repeat":
        frames.insert(k, list(frames[k]))
    elif name == "repeat_transfer":
        mine = [list(f) for f in frames if f[2] == owner]
        last = max(j for j, f in enumerate(frames) if f[2] == owner)
        frames[last + 1:last + 1] = mine
    elif name == "swap" and k + 1 < len(frames):
        frames[k], frames[k + 1] = frames[k + 1], frames[k]
    elif name == "random":
        frames.insert(k, [rng.choice(IDS), rng.randbytes(8), -1])
        return True
    return False


def run_can(kind: str, cases: int, rng: random.Random) -> Tally:
    framing, tally = make_framing(kind), Tally(kind)
    decoder = framing.decoder()
    catalogue = CANFD_FAULTS if kind == "canfd" else CAN_FAULTS
    window: set[tuple[int, bytes]] = set()
    chance_before = False
    for _ in range(cases):
        sent = traffic(rng)
        ids, datas, counts = framing.encode_many([i for i, _ in sent], [m for _, m in sent])
        owners = [j for j, n in enumerate(counts) for _ in range(n)]
        frames = [[i, d, o] for i, d, o in zip(ids, datas, owners)]
        name = rng.choice(catalogue)
        chance, touched = False, set()
        if name != "none":
            fault = canfd_fault if kind == "canfd" else can_fault
            chance = fault(rng, name, frames, touched)
        tally.faults[name] = tally.faults.get(name, 0) + 1
        tally.chance_faults += chance
        window_now = set(sent)
        try:
            got = decoder.feed_indexed([f[0] for f in frames], [f[1] for f in frames])
        except Exception:                      # noqa: BLE001 - any exception is the finding
            tally.crashes += 1
            tally.bad(f"{name}: {traceback.format_exc(limit=2)}")
            decoder = framing.decoder()
            got = []
        decoded = {(i, m) for _, i, m in got}
        for pair in decoded - window_now - window:
            if chance or chance_before:
                tally.chance_misdecodes += 1
            else:
                tally.misdecodes += 1
                tally.bad(f"{name}: id {pair[0]:#x} {pair[1].hex()}")
        intact = [p for j, p in enumerate(sent) if j not in touched]
        tally.intact += len(intact)
        tally.intact_delivered += sum(p in decoded for p in intact)
        tally.frames += len(frames)
        tally.cases += 1
        tally.state_peak_bytes = max(tally.state_peak_bytes, _can_state(decoder))
        window, chance_before = window_now, chance
    return tally


def _can_state(decoder) -> int:
    transfers = getattr(decoder, "_transfers", None)
    return 0 if transfers is None else sum(len(t.data) for t in transfers.values())


# --- serial ---------------------------------------------------------------------------------

SERIAL_FAULTS = ("none", "flip", "burst", "insert", "delete", "drop", "repeat", "swap", "cut")
SERIAL_CHANCE = {"insert", "delete", "cut"}


def serial_fault(rng: random.Random, name: str, frames: list[bytes]) -> bytes:
    k = rng.randrange(len(frames))
    if name == "drop" and len(frames) > 1:
        del frames[k]
    elif name == "repeat":
        frames.insert(k, frames[k])
    elif name == "swap" and k + 1 < len(frames):
        frames[k], frames[k + 1] = frames[k + 1], frames[k]
    stream = b"".join(frames)
    at = rng.randrange(len(stream))
    if name == "flip":                         # within a frame or its delimiter
        start = sum(map(len, frames[:k]))
        return flip(stream, [start * 8 + b for b in some_bits(rng, len(frames[k]) * 8)])
    if name == "burst":
        return burst(rng, stream)
    if name == "insert":
        return stream[:at] + rng.randbytes(rng.randint(1, 40)) + stream[at:]
    if name == "delete":
        return stream[:at] + stream[at + rng.randint(1, 3):]
    if name == "cut":                          # the rest arrives with the next case
        return stream[:at]
    return stream


def run_serial(cases: int, rng: random.Random) -> Tally:
    framing, tally = make_framing("serial"), Tally("serial")
    decoder = framing.decoder()
    window: set[tuple[int, bytes]] = set()
    for _ in range(cases):
        sent = traffic(rng)
        _, frames, _ = framing.encode_many([i for i, _ in sent], [m for _, m in sent])
        name = rng.choice(SERIAL_FAULTS)
        stream = serial_fault(rng, name, list(frames)) if name != "none" else b"".join(frames)
        tally.faults[name] = tally.faults.get(name, 0) + 1
        tally.chance_faults += name in SERIAL_CHANCE
        reads = _reads(rng, stream)
        window_now = set(sent)
        try:
            got = decoder.feed_batch([-1] * len(reads), reads).pairs() if reads else []
        except Exception:                      # noqa: BLE001
            tally.crashes += 1
            tally.bad(f"{name}: {traceback.format_exc(limit=2)}")
            decoder, got = framing.decoder(), []
        decoded = set(got)
        for pair in decoded - window_now - window:
            tally.misdecodes += 1
            tally.bad(f"{name}: id {pair[0]:#x} {pair[1].hex()}")
        intact = [p for p, f in zip(sent, frames) if f in stream and name != "cut"]
        tally.intact += len(intact)
        tally.intact_delivered += sum(p in decoded for p in intact)
        tally.frames += len(frames)
        tally.cases += 1
        tally.state_peak_bytes = max(tally.state_peak_bytes, len(decoder._buffer))
        window = window_now
    return tally


def _reads(rng: random.Random, stream: bytes) -> list[bytes]:
    """One read, or reads of random sizes (many small ones take the numpy path)."""
    if rng.random() < 0.5:
        return [stream] if stream else []
    reads, pos = [], 0
    while pos < len(stream):
        n = rng.randint(1, 80)
        reads.append(stream[pos:pos + n])
        pos += n
    return reads


# --- Message.decode -------------------------------------------------------------------------

MESSAGE_FAULTS = ("none", "flip", "burst", "cut", "extend", "random")


def run_message(cases: int, rng: random.Random) -> Tally:
    tally = Tally("message")
    for _ in range(cases):
        can_id = rng.choice(IDS)
        encoded = message(rng, can_id)
        name = rng.choice(MESSAGE_FAULTS)
        tally.faults[name] = tally.faults.get(name, 0) + 1
        data = {"none": lambda: encoded,
                "flip": lambda: flip(encoded, some_bits(rng, len(encoded) * 8)),
                "burst": lambda: burst(rng, encoded),
                "cut": lambda: encoded[:rng.randrange(len(encoded))],
                "extend": lambda: encoded + rng.randbytes(rng.randint(1, 8)),
                "random": lambda: rng.randbytes(len(encoded))}[name]()
        tally.chance_faults += name == "random"
        tally.intact += name == "none"
        try:
            decoded = TYPES[can_id].decode(data).encode()
        except CorruptMessage:
            decoded = None
        except Exception:                      # noqa: BLE001
            tally.crashes += 1
            tally.bad(f"{name}: {traceback.format_exc(limit=2)}")
            decoded = None
        if data == encoded:
            tally.intact_delivered += decoded is not None      # (a NaN may re-encode quietened)
        elif decoded is not None:              # bytes not sent decoded: chance only for random ones
            if name == "random":
                tally.chance_misdecodes += 1
            else:
                tally.misdecodes += 1
                tally.bad(f"{name}: id {can_id:#x} {data.hex()}")
        tally.frames += 1
        tally.cases += 1
    return tally


# --- driver -----------------------------------------------------------------------------------

def run_one(decoder: str, cases: int, seed: int) -> Tally:
    rng = random.Random(f"{seed}:{decoder}")
    start = time.perf_counter()
    tally = (run_serial(cases, rng) if decoder == "serial" else run_message(cases, rng) if decoder == "message"
             else run_can(decoder, cases, rng))
    tally.seconds = time.perf_counter() - start
    return tally


def spawn(decoder: str, cases: int, seed: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, __file__, "--child", decoder, "--cases", str(cases), "--seed", str(seed)],
                            stdout=subprocess.PIPE, text=True)


def collect(child: subprocess.Popen) -> tuple[dict, float]:
    """The child's tally and its peak RSS in MB (wait4's rusage: this child alone)."""
    out = child.stdout.read()
    _, status, usage = os.wait4(child.pid, 0)
    child.returncode = os.waitstatus_to_exitcode(status)
    if child.returncode != 0:
        raise SystemExit(f"fuzz child {child.args[3]} failed with exit {child.returncode}")
    return json.loads(out), usage.ru_maxrss / 1024


def report(rows: list[tuple[dict, float]]) -> bool:
    print(f"{'decoder':8} {'cases':>9} {'frames':>9} {'crashes':>7} {'misdecodes':>10} "
          f"{'chance: faults':>14} {'seen':>5} {'expected':>8} {'intact ok':>10} {'state B':>7} {'RSS MB':>7} {'s':>6}")
    ok = True
    for t, rss in rows:
        expected = t["chance_faults"] * P_CHANCE[t["decoder"]]
        intact = 100.0 * t["intact_delivered"] / t["intact"] if t["intact"] else float("nan")
        print(f"{t['decoder']:8} {t['cases']:9,} {t['frames']:9,} {t['crashes']:7} {t['misdecodes']:10} "
              f"{t['chance_faults']:14,} {t['chance_misdecodes']:5} {expected:8.3f} {intact:9.3f}% "
              f"{t['state_peak_bytes']:7} {rss:7.1f} {t['seconds']:6.1f}")
        for example in t["examples"]:
            print(f"    {example}")
        ok &= t["crashes"] == 0 and t["misdecodes"] == 0
    print("faults per decoder:", {t["decoder"]: t["faults"] for t, _ in rows})
    return ok


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("decoders", nargs="*", metavar="DECODER", help=f"any of {', '.join(DECODERS)} (default: all)")
    parser.add_argument("--cases", type=int, default=1_000_000)
    parser.add_argument("--seed", type=int, default=10)
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--child", choices=DECODERS, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(asdict(run_one(args.child, args.cases, args.seed))))
        return 0
    unknown = set(args.decoders) - set(DECODERS)
    if unknown:
        parser.error(f"unknown decoder(s) {sorted(unknown)}; expected any of {', '.join(DECODERS)}")
    rows, pending = [], list(args.decoders or DECODERS)
    running: list[subprocess.Popen] = []
    while pending or running:
        while pending and len(running) < args.jobs:
            running.append(spawn(pending.pop(0), args.cases, args.seed))
        rows.append(collect(running.pop(0)))
    return 0 if report(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
