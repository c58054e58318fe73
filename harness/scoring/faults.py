"""The faults a profile injects, named in summary.json ("faults") and report.html, each with the
metrics that show what became of it (the FSW's counts, truth-based errors, the tracker status).

A fault that breaks the run (an FSW crash, hang or flood, a dead link) is named by
summary.broken; the profile's link loss is listed here too, since the bench caused it.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

from harness.profile import Profile

LINK = ("frames_lost", "frames_corrupted", "samples_missing")
GYRO = ("rate_error_max_deg_s", "attitude_error_max_arcsec", "tracker_only_seconds")
FRAME_FAULTS = {   # profile field -> (name, what the bench counted it in)
    "drop_probability": ("frame_drop", "frames_dropped_injected"),
    "corrupt_probability": ("frame_corrupt", "frames_corrupted_injected"),
    "duplicate_probability": ("frame_duplicate", "frames_duplicated_injected"),
    "garbage_probability": ("frame_garbage", "frames_garbage_injected"),
}


@dataclass(frozen=True)
class InjectedFault:
    fault: str                    # frame_drop|_corrupt|_duplicate|_garbage, gyro_dead|_stuck|_noisy, tracker_invalid, link_loss
    what: str                     # what it hit, in words
    from_met: float | None        # None: the whole run
    until_met: float | None       # None: to the end
    evidence: tuple[str, ...]     # metrics of summary.json that show it

    def row(self, metrics: dict) -> dict:
        out = asdict(self)
        out["evidence"] = {name: metrics.get(name) for name in self.evidence}
        return out


def injected_faults(profile: Profile) -> tuple[InjectedFault, ...]:
    start = float(profile.run.start_met)
    out = [InjectedFault(name, f"downlink data messages, p = {getattr(profile.faults, key):g}", None, None,
                         (counted, "frames_corrupted_missed", *LINK) if name == "frame_corrupt" else (counted, *LINK))
           for key, (name, counted) in FRAME_FAULTS.items() if getattr(profile.faults, key) > 0]
    for f in profile.gyros.failures:
        out.append(InjectedFault(f"gyro_{f.mode}", f"gyro {f.gyro}", start + f.at_s,
                                 None if f.until_s is None else start + f.until_s, GYRO))
    for name, tracker in (("AST1", profile.trackers.ast1), ("AST2", profile.trackers.ast2)):
        if tracker.enabled:
            out += [InjectedFault("tracker_invalid", name, start + a, start + b,
                                  ("attitude_status_seconds", "attitude_resets", "tracker_measurements_accepted"))
                    for a, b in tracker.outages]
    if profile.faults.link_loss_at_s is not None:
        out.append(InjectedFault("link_loss", "every downlink frame, SYNC included", start + profile.faults.link_loss_at_s,
                                 None, ("frames_dropped_injected",)))
    return tuple(out)
