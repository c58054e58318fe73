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
from icd.bulk import empty
from icd.messages import SAMPLE_RATE_VALID, FswSample

SCHEMAS = Path(__file__).with_name("foxglove_schemas")
LOG_SCHEMA = "foxglove.Log"
FRAME_TRANSFORM_SCHEMA = "foxglove.FrameTransform"
INERTIAL, BODY_TRUTH, BODY_ESTIMATE = "inertial", "body_truth", "body_estimate"
MESSAGE_PERIOD_MS = 10.0      # one S-SIRU message period: a pull-to-pull message step of 1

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


def frame_transform_row(time: TimeBase, met: float, child: str, q: list[float]) -> bytes:
    """q_BI (x, y, z, w; R(q) maps body to inertial) is the body frame's orientation in the
    inertial frame, which is what FrameTransform.rotation holds for parent inertial, child body.
    q: Python floats (%r of a numpy float is not JSON)."""
    return (_TF_ROW % (*time.stamp(met), child, *q)).encode()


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


def pull_step_envelopes(index: np.ndarray, counts: np.ndarray, prev: int | None) -> list[list[float]]:
    """[min, max] per truth frame of the true message step between consecutive pulls, in ms of
    nominal message period (0 stale, 10, 20 one skipped); the run's first pull has no step."""
    steps = np.diff(index, prepend=index[:1] if prev is None else [prev]) * MESSAGE_PERIOD_MS
    lo, hi = steps.copy(), steps
    if prev is None:
        lo[0], hi[0] = np.inf, -np.inf
    return _envelope_rows(np.asarray(counts), lo, hi)


def last_rows(att: np.ndarray, counts: list[int]) -> list[tuple[float, list[float], list[float]] | None]:
    """(met, q, rate) of each frame's last 10 Hz truth attitude row (None for a frame without)."""
    ends = np.cumsum(counts) - 1
    have = np.asarray(counts) > 0
    rows = att[ends[have]]
    found = iter(zip(rows["met"].tolist(), rows["q"].tolist(), rows["rate"].tolist()))
    return [next(found) if h else None for h in have.tolist()]


def _envelope_rows(counts: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> list[list[float]]:
    """Per frame [min of lo, max of hi] over its rows; NaN where it has none (or only +-inf)."""
    out = [[math.nan, math.nan] for _ in range(len(counts))]
    have = np.flatnonzero(counts)
    if len(have):
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])[have]
        mins, maxs = np.minimum.reduceat(lo, starts), np.maximum.reduceat(hi, starts)
        for i, a, z in zip(have.tolist(), mins.tolist(), maxs.tolist()):
            out[i] = [a if math.isfinite(a) else math.nan, z if math.isfinite(z) else math.nan]
    return out


def _dt_and_rate(dtype: np.dtype) -> np.dtype:
    """A view of FSW_SAMPLE records as one (4,) float32 field: dt then rate x, y, z (adjacent in
    the ICD layout), so that the columns come out in one strided copy."""
    (at, rate_at) = dtype.fields["dt"][1], dtype.fields["rate"][1]
    assert rate_at == at + 4, "FSW_SAMPLE: rate must follow dt"
    return np.dtype({"names": ["v"], "formats": [("<f4", (4,))], "offsets": [at], "itemsize": dtype.itemsize})


_SAMPLE_VIEW = _dt_and_rate(empty(FswSample, 0).dtype)


def sample_envelopes(seconds: list[int], counts: list[int], samples: np.ndarray) -> list[bytes | None]:
    """One envelope row per major frame (None where the FSW sent no sample with a rate): min and
    max of dt and of each rate axis over the samples with a rate, one set of numpy calls per batch."""
    cols = np.ascontiguousarray(samples.view(_SAMPLE_VIEW)["v"].T)       # (4, rows) float32
    invalid = np.flatnonzero((samples["flags"] & SAMPLE_RATE_VALID) == 0)
    lo, hi = cols.copy(), cols
    lo[:, invalid], hi[:, invalid] = np.inf, -np.inf
    counts_a = np.asarray(counts)
    edges = np.cumsum(counts_a)
    valid = counts_a - np.bincount(np.searchsorted(edges, invalid, side="right"), minlength=len(counts))[:len(counts)]
    have = np.flatnonzero(counts_a)
    rows: list[bytes | None] = [None] * len(counts)
    if not len(have):
        return rows
    starts = (edges - counts_a)[have]
    mins = np.minimum.reduceat(lo, starts, axis=1).T.tolist()
    maxs = np.maximum.reduceat(hi, starts, axis=1).T.tolist()
    for i, a, z in zip(have.tolist(), mins, maxs):
        if valid[i]:
            values = [a[0] * 1e3, z[0] * 1e3, *a[1:], *z[1:]]
            if not math.isfinite(sum(values)):
                values = [Raw(num(v)) for v in values]
            rows[i] = (_ENVELOPE_ROW % (seconds[i], int(valid[i]), *values)).encode()
    return rows


def layout_path() -> Path:
    """The shipped Foxglove layout (docs/foxglove/messenger-hil-layout.json, installed with the package)."""
    return Path(__file__).parents[1] / "foxglove" / "messenger-hil-layout.json"
