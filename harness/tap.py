"""`hil run --tap FILE`: every CAN frame the harness puts on the bus and takes off it, written live
through python-can's own writers (can.Logger picks BLF, ASC, CSV, candump .log, MF4, ... by the
file's extension), so a python-can user can watch a run whose bus lives inside the bench's
private network namespace. Timestamps are wall time, as a bus logger would stamp them."""
from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import can

from icd.transport import Transport

CHANNEL = "hil"
MAX_STANDARD_ID = 0x7FF


class TappedTransport(Transport):
    """The link's transport, with a can.Logger beside it for both directions (downlink is_rx False)."""

    def __init__(self, inner: Transport, path: Path, is_fd: bool) -> None:
        self.inner, self.is_fd = inner, is_fd
        self.logger = can.Logger(str(path))

    def __getattr__(self, name: str):           # capacity and the like: the inner transport's
        return getattr(self.inner, name)

    def _log(self, can_ids: Sequence[int], datas: Sequence[bytes], is_rx: bool) -> None:
        stamp = time.time()
        for can_id, data in zip(can_ids, datas):
            self.logger.on_message_received(can.Message(
                timestamp=stamp, arbitration_id=can_id, is_extended_id=can_id > MAX_STANDARD_ID, data=data,
                is_fd=self.is_fd, bitrate_switch=self.is_fd, is_rx=is_rx, channel=CHANNEL))

    def send_many(self, can_ids: Sequence[int], datas: Sequence[bytes], is_fd: bool = False) -> None:
        self.inner.send_many(can_ids, datas, is_fd)
        self._log(can_ids, datas, is_rx=False)

    def recv_many(self, timeout: float) -> tuple[list[int], list[bytes]]:
        can_ids, datas = self.inner.recv_many(timeout)
        self._log(can_ids, datas, is_rx=True)
        return can_ids, datas

    @property
    def pending(self) -> int:
        return self.inner.pending

    def close(self) -> None:
        try:
            self.inner.close()
        finally:
            self.logger.stop()
