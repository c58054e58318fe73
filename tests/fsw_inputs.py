"""A scenario MajorFrame as the FSW's on_second sees it: ImuPull records, TrackerMessage records and
the name of the tracker that sent each (fsw_under_test.runtime.FlightSoftware.on_second)."""
from __future__ import annotations

import numpy as np

from icd.bulk import to_records
from icd.messages import TRACKER_CAN_IDS, ImuPull, TrackerMessage

TRACKER_BY_ID = {can_id: name for name, can_id in TRACKER_CAN_IDS.items()}
NO_TRACKERS = to_records(TrackerMessage, [])


def frame_inputs(frame) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(pulls, trackers, tracker names) of one major frame, in bus order."""
    return frame.pulls, frame.trackers, [TRACKER_BY_ID[i] for i in frame.tracker_ids.tolist()]


def pull_records(pulls: list[ImuPull]) -> np.ndarray:
    return to_records(ImuPull, pulls)
