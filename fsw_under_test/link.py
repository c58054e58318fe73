"""Link bookkeeping every build shares, one second at a time: duplicate pulls and tracker messages
dropped, sequence gaps counted as lost frames, pulls whose embedded S-SIRU CRC fails counted."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from icd import crc
from icd.bulk import decode_records, message_dtype
from icd.messages import ImuMessage, ImuPull

TRACKER_SEQ_MODULUS = 256
IMU_AT = message_dtype(ImuPull).fields["imu"][1]            # the S-SIRU message inside an IMU_PULL
IMU_BODY = slice(IMU_AT, IMU_AT + ImuMessage.size() - 2)   # what its CRC covers


@dataclass
class LinkBook:
    last_pull_seq: int | None = None
    last_tracker_seq: dict[int, int] = field(default_factory=dict)   # per tracker CAN id
    lost: int = 0
    embedded_corrupt: int = 0

    def pulls(self, messages: list[bytes]) -> np.ndarray:
        """ImuPull records of the pulls to process, from their checked messages: a pull_seq not
        above every earlier one is a duplicate (or a late copy: already processed); then those
        whose S-SIRU message fails its own CRC are counted out."""
        pulls = decode_records(ImuPull, messages)
        if not len(pulls):
            return pulls
        fresh = self._fresh(pulls["pull_seq"].astype(np.int64))
        good = crc.rows(pulls.view(np.uint8).reshape(len(pulls), -1)[:, IMU_BODY]) == pulls["imu"]["crc"]
        if fresh is None:                        # every pull new
            self.embedded_corrupt += len(pulls) - int(np.count_nonzero(good))
            return pulls[good]
        self.embedded_corrupt += int(np.count_nonzero(fresh & ~good))
        return pulls[fresh & good]

    def _fresh(self, seq: np.ndarray) -> np.ndarray | None:
        """Which pulls are new (None: all of them, the usual case: increasing), gaps counted."""
        last = self.last_pull_seq
        first, final = int(seq[0]), int(seq[-1])
        if (last is None or first > last) and (len(seq) == 1 or bool((seq[1:] > seq[:-1]).all())):
            self.lost += (0 if last is None else first - last - 1) + final - first - (len(seq) - 1)
            self.last_pull_seq = final
            return None
        last = -1 if last is None else last
        highest = np.maximum.accumulate(np.concatenate([[last], seq[:-1]]))   # before each pull
        fresh = seq > highest
        gaps = seq[fresh] - highest[fresh] - 1
        if self.last_pull_seq is None:
            gaps[0] = 0                          # the first pull seen starts the count
        self.lost += int(gaps.sum())
        self.last_pull_seq = int(max(highest[-1], seq[-1]))
        return fresh

    def trackers(self, can_ids: list[int], seq: list[int]) -> list[bool]:
        """Which tracker messages to process: a repeat of its tracker's previous seq is a duplicate;
        a jump counts the messages missed (mod 256). A second has a few: plain Python."""
        keep = []
        for can_id, s in zip(can_ids, seq):
            last = self.last_tracker_seq.get(can_id)
            keep.append(last is None or s != last)
            if last is not None and s != last:
                self.lost += (s - last - 1) % TRACKER_SEQ_MODULUS
            self.last_tracker_seq[can_id] = s
        return keep
