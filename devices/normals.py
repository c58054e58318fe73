"""Standard normal draws taken a few at a time without a Generator call each."""
from __future__ import annotations

import numpy as np


class Normals:
    """One Generator's standard_normal stream, drawn ahead in blocks for callers that take a few
    values at a time (the closed loop's S-SIRU takes ~2 samples per 50 Hz cycle: a Generator call
    each costs more than the arithmetic). numpy's draws do not depend on the batch sizes, so the
    values and their order are those of direct calls. take() (large batches: the open loop's
    chunks) draws nothing ahead."""
    BLOCK = 1024

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self._ahead: list[float] = []
        self._pos = 0

    def take(self, n: int) -> np.ndarray:
        """n values as an array: what was drawn ahead, then a direct call for the rest."""
        if n <= len(self._ahead) - self._pos:
            return np.array(self.take_list(n))
        head, self._ahead, self._pos = self._ahead[self._pos:], [], 0
        return np.concatenate([head, self.rng.standard_normal(n - len(head))]) if head else self.rng.standard_normal(n)

    def take_list(self, n: int) -> list[float]:
        if self._pos + n > len(self._ahead):
            self._ahead = self._ahead[self._pos:] + self.rng.standard_normal(max(self.BLOCK, n)).tolist()
            self._pos = 0
        out = self._ahead[self._pos:self._pos + n]
        self._pos += n
        return out
