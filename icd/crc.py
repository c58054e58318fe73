"""CRC-16/CCITT-FALSE (binascii.crc_hqx) in bulk with numpy, bit-identical to crc_hqx.

The CRC register update is linear over GF(2): crc(data, init) = crc(data, 0) ^ crc(zeros, init).
So the CRC of a fixed-length row is the XOR of one table entry per byte (the byte's contribution
at its distance from the row's end) and of the init's contribution: `rows()` does a matrix of rows
in two numpy calls, about half the cost of a crc_hqx call per row. `step()` runs a few bytes
through the register for many states at once (the serial framing's link CRC from a message CRC).
"""
from __future__ import annotations

import binascii
from functools import lru_cache

import numpy as np

INIT = 0xFFFF
FEW_ROWS = 8            # below this, a crc_hqx call per row is cheaper than the numpy calls
TABLE = np.array([binascii.crc_hqx(bytes([b]), 0) for b in range(256)], np.uint16)


def step(state: np.ndarray, byte: np.ndarray) -> np.ndarray:
    """The register after one more byte, elementwise (int arrays; crc_hqx's table update)."""
    return ((state << 8) & 0xFFFF) ^ TABLE[(state >> 8) ^ byte]


@lru_cache(maxsize=None)
def _tables(length: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat contributions [d * 256 + v] of byte v at distance d from the row end (init 0), for
    d < length, and each column's offset into them (the last column has d = 0)."""
    table = [TABLE.astype(np.intp)]
    while len(table) < length:
        table.append(step(table[-1], 0))     # one more zero byte after it
    return np.array(table, np.uint16).ravel(), np.arange(length - 1, -1, -1) * 256


@lru_cache(maxsize=None)
def _zeros(length: int, init: int) -> int:
    return binascii.crc_hqx(bytes(length), init)


def rows(matrix: np.ndarray, init: int = INIT) -> np.ndarray:
    """(n,) uint16: crc_hqx(row, init) of each row of an (n, length) uint8 matrix."""
    n, length = matrix.shape
    if n < FEW_ROWS or length == 0:
        data = np.ascontiguousarray(matrix).tobytes()
        return np.array([binascii.crc_hqx(data[i:i + length], init) for i in range(0, n * length, length)] if length
                        else [init] * n, np.uint16)
    table, offsets = _tables(length)
    return np.bitwise_xor.reduce(table.take(matrix + offsets), axis=1) ^ np.uint16(_zeros(length, init))
