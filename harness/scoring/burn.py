"""The TCM burn of the first tcm_dv_m_s command after the warm-up, scored against the truth.

True dV of the burn: |dv_end - dv_cmd|, dv_cmd the truth dv at the last control cycle ending at
or before the command's MET, dv_end the truth dv at the first cycle ending BURN_SETTLE_S or more
after the last cycle ending with a valve open (valves open after the command and before
Burn.until). Burn time T = (last - first cycle end with a valve open) + one cycle: the open
cycles from the first one's start to the last one's end.
  tcm_dv_error_mm_s       = (true dV - target) * 1000 (positive: over-burn)
  tcm_burn_time_s         = T
  tcm_burn_time_error_ms  = (T - target / (true dV / T)) * 1000: T less the time the same mean
                            true acceleration needed for the target (positive: burned too long)
  tcm_dv_fsw_mm_s         = (FSW dv - true dV) * 1000, FSW dv from the first FSW_CONTROL that
                            reports the cut-off (its cutoff_met), true dV |dv - dv_cmd| at the
                            end of the cycle it cut off at (the FSW stops integrating there; the
                            valves' tail-off after it is in tcm_dv_error_mm_s): the FSW's dV
                            measurement error.
None where the run holds no such data (no valve opened, the run ended within BURN_SETTLE_S of
the last open cycle, no cut-off reported).
"""
from __future__ import annotations

import math

import numpy as np

from harness.scoring.commands import Burn
from icd.messages import CONTROL_CUT_OFF, CONTROL_HZ, FswControl

BURN_SETTLE_S = 1.0          # valves closed this long: the burn's dV is final
CYCLE_S = 1.0 / CONTROL_HZ


class BurnScore:
    def __init__(self, burn: Burn | None) -> None:
        self.burn = burn
        self.dv_cmd: np.ndarray | None = None
        self.first_open = self.last_open = math.nan
        self.dv_end: np.ndarray | None = None
        self.cycle_dv: dict[int, np.ndarray] = {}            # round(met * 50) -> truth dv then (burn only)
        self.fsw: FswControl | None = None

    def add(self, rows: np.ndarray, controls: list[FswControl]) -> None:
        """rows: TRUTH_CONTROL rows of a batch, in time order; controls: its FSW_CONTROL messages."""
        b = self.burn
        if b is None:
            return
        met, dv = rows["met"], rows["dv"]
        before = met <= b.met
        if before.any():
            self.dv_cmd = dv[np.flatnonzero(before)[-1]].copy()
        elif self.dv_cmd is None and len(met):
            self.dv_cmd = dv[0].copy()              # the command came before the first cycle
        burning = (met > b.met) & (met <= b.until) & (rows["valves"] != 0)
        if burning.any():
            k = np.flatnonzero(burning)
            self.first_open = met[k[0]] if math.isnan(self.first_open) else self.first_open
            self.last_open, self.dv_end = float(met[k[-1]]), None
        if self.dv_end is None and math.isfinite(self.last_open):
            settled = np.flatnonzero(met >= self.last_open + BURN_SETTLE_S)
            if len(settled):
                self.dv_end = dv[settled[0]].copy()
        inside = (met > b.met - 1.0) & (met <= b.until + 1.0)
        for m, v in zip(met[inside].tolist(), dv[inside]):
            self.cycle_dv[round(m / CYCLE_S)] = v
        for c in controls:
            cut = (c.flags & CONTROL_CUT_OFF) or math.isfinite(c.cutoff_met)
            if self.fsw is None and cut and c.second + 1 > b.met:
                self.fsw = c

    def _true_dv(self, dv: np.ndarray | None) -> float | None:
        if dv is None or self.dv_cmd is None:
            return None
        return float(np.linalg.norm(dv - self.dv_cmd))

    def metrics(self) -> dict:
        if self.burn is None:
            return dict.fromkeys(("tcm_dv_error_mm_s", "tcm_burn_time_s", "tcm_burn_time_error_ms", "tcm_dv_fsw_mm_s"))
        target, true = self.burn.target_m_s, self._true_dv(self.dv_end)
        span = self.last_open - self.first_open + CYCLE_S if math.isfinite(self.last_open) else None
        time_error = span * (1.0 - target / true) * 1e3 if true and span is not None else None
        fsw = None
        if self.fsw is not None:
            at = self._true_dv(self.cycle_dv.get(round(self.fsw.cutoff_met / CYCLE_S))) \
                if math.isfinite(self.fsw.cutoff_met) else None
            fsw = (float(self.fsw.dv) - at) * 1e3 if at is not None else None
        return {"tcm_dv_error_mm_s": (true - target) * 1e3 if true is not None else None,
                "tcm_burn_time_s": span if true is not None else None,
                "tcm_burn_time_error_ms": time_error, "tcm_dv_fsw_mm_s": fsw}
