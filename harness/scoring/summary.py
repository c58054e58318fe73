"""A scored run: its criteria (pass/fail against the profile's limits), metrics, and whether it broke."""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Sequence

import numpy as np

from harness.metrics import unit_of
from harness.profile import Criterion
from harness.recording import Event

BREAKING_EVENTS = ("fsw_crash", "fsw_babbling", "link_dead", "interrupted")


@dataclass
class CriterionResult:
    name: str
    value: float | None
    limit: float
    passed: bool
    unit: str = ""          # the metric's (harness.metrics), for value and limit alike

    def describe(self) -> str:
        return f"{self.name}: {self.value!r} (limit {self.limit!r}) {self.unit}".rstrip()


@dataclass
class Summary:
    passed: bool
    profile: str
    fsw: str
    link: str
    clock: str
    seed: int | None
    sim_seconds: float
    wall_seconds: float | None
    criteria: list[CriterionResult] = field(default_factory=list)
    metrics: dict = field(default_factory=dict)
    broken: str | None = None
    faults: list[dict] = field(default_factory=list)   # injected faults and their evidence (scoring.faults)
    notes: list[str] = field(default_factory=list)     # what the verdict must not hide (scoring.notes)

    def to_dict(self) -> dict:
        """JSON-safe (non-finite floats -> None), keys as in summary.json."""
        return json_safe(asdict(self))

    @classmethod
    def from_dict(cls, data: dict) -> Summary:
        """The inverse of to_dict (summary.json read back; None metrics stay None)."""
        criteria = [CriterionResult(**c) for c in data.get("criteria", [])]
        known = {f: data[f] for f in cls.__dataclass_fields__ if f in data and f != "criteria"}
        return cls(**known, criteria=criteria)


def json_safe(value):
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def evaluate(criteria: Sequence[Criterion], metrics: dict) -> list[CriterionResult]:
    results = []
    for c in criteria:
        value = metrics.get(c.metric)
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            results.append(CriterionResult(c.label, float(value), c.limit, bool(c.passes(value)), unit_of(c.metric)))
        else:
            why = "missing" if value is None else "not a finite number"
            results.append(CriterionResult(f"{c.label} (metric '{c.metric}' {why})", None, c.limit, False,
                                           unit_of(c.metric)))
    return results


def broken_reason(events: list[Event], complete: bool) -> str | None:
    """A run is broken when it recorded a BREAKING_EVENTS event, or did not stop cleanly."""
    for e in events:
        if e.kind in BREAKING_EVENTS:
            return describe(e)
    if not complete:
        return "incomplete recording: no MCAP footer (the harness was killed?)"
    if not any(e.kind == "stopped" for e in events):
        return "incomplete run: no 'stopped' event"
    return None


def describe(e: Event) -> str:
    if e.kind == "fsw_crash":
        tail = [line.strip() for line in (e.details.get("stderr") or "").splitlines() if line.strip()][-3:]
        said = f"; the FSW's stderr ends: {' | '.join(tail)[-400:]} (all of it in fsw.stderr.log)" if tail else ""
        return f"fsw_crash: exit {e.details.get('exit_code')}{said}"
    shown = {k: v for k, v in e.details.items() if k != "stderr"}
    return e.kind + (": " + ", ".join(f"{k} {v}" for k, v in shown.items()) if shown else "")
