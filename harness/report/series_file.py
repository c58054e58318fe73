"""attitude_series.npy: the per-second attitude joins of one run, appended as the run goes.

A NumPy .npy file (format 1.0) of structured rows, written with a fixed-length header that is
rewritten with the final row count when the writer closes, so the run holds none of it in
memory; `np.load` reads it (Monte Carlo aggregates runs from it without reloading the MCAP).
A writer killed before close leaves the header claiming zero rows; `load_series` then counts
the rows from the file size.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.scoring.attitude_join import ROW, bias_error, nees3, nees6

SERIES_FILE = "attitude_series.npy"
_HEADER_BYTES = 512


def _header(rows: int) -> bytes:
    text = repr({"descr": ROW.descr, "fortran_order": False, "shape": (rows,)})
    magic = b"\x93NUMPY\x01\x00"
    body = text.encode("latin1")
    pad = _HEADER_BYTES - len(magic) - 2 - len(body) - 1
    if pad < 0:
        raise AssertionError("attitude series header does not fit")
    return magic + (_HEADER_BYTES - len(magic) - 2).to_bytes(2, "little") + body + b" " * pad + b"\n"


class SeriesWriter:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file = open(self.path, "wb")
        self._file.write(_header(0))
        self.rows = 0

    def add(self, rows: np.ndarray) -> None:
        """harness.scoring.attitude_join.ROW rows."""
        if len(rows):
            self._file.write(rows.tobytes())
            self.rows += len(rows)

    def close(self) -> None:
        if self._file.closed:
            return
        self._file.seek(0)
        self._file.write(_header(self.rows))
        self._file.close()


@dataclass
class AttitudeSeries:
    """Columns of a run's attitude series, with the derived errors Monte Carlo aggregates."""
    rows: np.ndarray

    def __len__(self) -> int:
        return len(self.rows)

    def __getattr__(self, name: str):
        if name != "rows" and name in ROW.names:
            return self.rows[name]
        raise AttributeError(name)

    @property
    def bias_error(self) -> np.ndarray:
        return bias_error(self.rows)

    @property
    def nees(self) -> np.ndarray:
        return nees6(self.rows)

    @property
    def nees_attitude(self) -> np.ndarray:
        return nees3(self.rows)


def load_series(path: str | Path) -> AttitudeSeries:
    data = Path(path).read_bytes()
    rows = np.frombuffer(data, ROW, count=(len(data) - _HEADER_BYTES) // ROW.itemsize, offset=_HEADER_BYTES)
    return AttitudeSeries(rows.copy())
