"""The one place where MET (seconds of spacecraft clock) and MCAP time (ns) are converted.

A recording's log_time and publish_time are MESSENGER's launch (2004-08-03 06:15:56 UTC) as ns
since the Unix epoch plus MET in ns, so Foxglove's timeline reads 2004 dates while MET stays
recoverable exactly: the "time" metadata record states the epoch and the rule. Recordings from
before that record existed have log_time = MET ns: a missing record reads as epoch 0.
"""
from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timezone

LAUNCH_UTC = datetime(2004, 8, 3, 6, 15, 56, tzinfo=timezone.utc)
LAUNCH_EPOCH_NS = int(LAUNCH_UTC.timestamp()) * 1_000_000_000
TIME_RECORD = "time"                     # MCAP metadata record name
RULE = "log_time = publish_time = epoch_ns + round(MET * 1e9); MET = (log_time - epoch_ns) / 1e9"


@dataclass(frozen=True)
class TimeBase:
    epoch_ns: int = LAUNCH_EPOCH_NS

    def log_time(self, met: float) -> int:
        """ns on the recording's clock of a MET in seconds (MET is never negative)."""
        return self.epoch_ns + max(0, int(round(met * 1e9)))

    def met(self, log_time: int) -> float:
        return (log_time - self.epoch_ns) / 1e9

    def stamp(self, met: float) -> tuple[int, int]:
        """(sec, nsec) of a MET on the recording's clock: Foxglove's `time` fields."""
        return divmod(self.log_time(met), 1_000_000_000)

    def metadata(self) -> dict[str, str]:
        utc = datetime.fromtimestamp(self.epoch_ns / 1e9, timezone.utc).isoformat().replace("+00:00", "Z")
        return {"epoch_ns": str(self.epoch_ns), "epoch_utc": utc, "epoch": "MESSENGER launch" if
                self.epoch_ns == LAUNCH_EPOCH_NS else "custom", "rule": RULE}

    @classmethod
    def from_metadata(cls, records: dict[str, dict[str, str]]) -> "TimeBase":
        """The recording's time base; 0 (log_time = MET ns) where it has no "time" record."""
        return cls(int(records.get(TIME_RECORD, {}).get("epoch_ns", 0)))
