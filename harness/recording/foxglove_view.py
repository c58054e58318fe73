"""Channels written for Foxglove only (the bench's reader skips them): events as foxglove.Log,
truth and estimated attitude as foxglove.FrameTransform, and a per-second envelope of the FSW's
50/100 Hz samples, so that the paper's figures plot at 1 Hz without decoding the record blocks.

The two well-known schemas are Foxglove's own jsonschema definitions, shipped unchanged in
foxglove_schemas/ (docs/RECORDING.md says why they are declared here rather than written
through the foxglove-sdk package). Rows are %-templates like the other JSON rows: a few
microseconds per second of MET.
"""
from __future__ import annotations

import json
import math
from functools import cache
from pathlib import Path

import numpy as np

from harness.recording.json_rows import Col, Raw, num
from harness.recording.timebase import TimeBase
from icd.messages import SAMPLE_RATE_VALID

SCHEMAS = Path(__file__).with_name("foxglove_schemas")
LOG_SCHEMA = "foxglove.Log"
FRAME_TRANSFORM_SCHEMA = "foxglove.FrameTransform"
INERTIAL, BODY_TRUTH, BODY_ESTIMATE = "inertial", "body_truth", "body_estimate"

# foxglove.LogLevel: 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL
INFO, WARNING, ERROR = 2, 3, 4
EVENT_LEVELS = {"fsw_crash": ERROR, "fsw_babbling": ERROR, "link_dead": ERROR, "interrupted": WARNING}

ENVELOPE_COLS = (Col("second", "int"), Col("samples", "int", doc="FSW_SAMPLEs with a rate this second"),
                 Col("dt_min_ms", "float", doc="smallest FSW dt (the step its rate was computed over), ms"),
                 Col("dt_max_ms", "float", doc="largest FSW dt, ms"),
                 Col("rate_min", "float", 3, "smallest FSW body rate x, y, z this second, rad/s"),
                 Col("rate_max", "float", 3, "largest FSW body rate x, y, z this second, rad/s"))

_TF_ROW = ('{"timestamp":{"sec":%d,"nsec":%d},"parent_frame_id":"' + INERTIAL + '","child_frame_id":"%s",'
           '"translation":{"x":0.0,"y":0.0,"z":0.0},"rotation":{"x":%r,"y":%r,"z":%r,"w":%r}}')
_ENVELOPE_ROW = ('{"second":%d,"samples":%d,"dt_min_ms":%r,"dt_max_ms":%r,"rate_min":[%r,%r,%r],'
                 '"rate_max":[%r,%r,%r]}')


@cache
def well_known_schema(name: str) -> bytes:
    """Foxglove's jsonschema of foxglove.Log or foxglove.FrameTransform, as shipped."""
    return (SCHEMAS / f"{name.removeprefix('foxglove.')}.json").read_bytes()


def frame_transform_row(time: TimeBase, met: float, child: str, q) -> bytes:
    """q_BI (x, y, z, w; R(q) maps body to inertial) is the body frame's orientation in the
    inertial frame, which is what FrameTransform.rotation holds for parent inertial, child body."""
    return (_TF_ROW % (*time.stamp(met), child, *map(float, q))).encode()


def plausible_rotation(q) -> bool:
    """FSW_ATTITUDE sends q = 0 before its first estimate: no transform for that second."""
    norm = math.fsum(float(v) * float(v) for v in q)
    return math.isfinite(norm) and abs(norm - 1.0) < 0.1


def log_row(time: TimeBase, kind: str, met: float, details: dict) -> bytes:
    text = ", ".join(f"{k}={v}" for k, v in details.items())
    stamp = time.stamp(met if math.isfinite(met) else 0.0)
    return json.dumps({"timestamp": {"sec": stamp[0], "nsec": stamp[1]}, "level": EVENT_LEVELS.get(kind, INFO),
                       "message": f"{kind}: {text}" if text else kind, "name": "harness", "file": "", "line": 0},
                      default=str).encode()


def sample_envelopes(seconds: list[int], counts: list[int], samples: np.ndarray) -> list[bytes | None]:
    """One envelope row per major frame (None where the FSW sent no sample with a rate):
    min and max of dt and of each rate axis, one set of numpy calls for the whole batch."""
    frame = np.repeat(np.arange(len(counts)), counts)
    valid = (samples["flags"] & SAMPLE_RATE_VALID) != 0
    frame, dt, rate = frame[valid], samples["dt"][valid].astype(float) * 1e3, samples["rate"][valid].astype(float)
    n = np.bincount(frame, minlength=len(counts))
    if not len(frame):
        return [None] * len(counts)
    starts = np.concatenate([[0], np.cumsum(n)[:-1]])[n > 0]
    lo = np.column_stack([np.minimum.reduceat(dt, starts), np.minimum.reduceat(rate, starts)])
    hi = np.column_stack([np.maximum.reduceat(dt, starts), np.maximum.reduceat(rate, starts)])
    rows: list[bytes | None] = [None] * len(counts)
    for i, mins, maxs in zip(np.flatnonzero(n).tolist(), lo.tolist(), hi.tolist()):
        values = [mins[0], maxs[0], *mins[1:], *maxs[1:]]
        if not math.isfinite(sum(values)):
            values = [Raw(num(v)) for v in values]
        rows[i] = (_ENVELOPE_ROW % (seconds[i], int(n[i]), *values)).encode()
    return rows


def layout_path() -> Path:
    """The shipped Foxglove layout (docs/foxglove/messenger-hil-layout.json, installed with the package)."""
    return Path(__file__).parents[1] / "foxglove" / "messenger-hil-layout.json"
