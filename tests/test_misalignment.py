"""AST2-vs-AST1 relative alignment by low-pass filtering q_err (AAS 06-086, Eq. 2, Table 6)."""
from __future__ import annotations

import numpy as np

from fsw_inputs import frame_inputs
from harness.profile import parse_profile
from harness.scenario import Scenario
from fsw_under_test.attitude.misalignment import MisalignmentFilter
from fsw_under_test.attitude.tracker_meas import TrackerParams, decode_trackers

TABLE6_OCT27 = np.array([1333.4, -640.9, -428.3])    # AST2 coordinates, arcsec
PARAMS = TrackerParams()


def run(seconds: int, ast2: str = ""):
    prof = parse_profile(f'[run]\nname = "mis"\nduration_s = {seconds}\n[trackers.ast2]\nenabled = true\n'
                         f'misalignment_arcsec = {TABLE6_OCT27.tolist()}\n{ast2}\n')
    filt, history = MisalignmentFilter(time_constant_s=1800.0), []
    for frame in Scenario(prof).major_frames(seconds):
        _, trackers, names = frame_inputs(frame)
        filt.update(decode_trackers(names, trackers, PARAMS))
        history.append((filt.pairs, filt.ast2_arcsec.copy()))
    return filt, history


def test_table6_misalignment_is_recovered_within_1_arcsec():
    filt, _ = run(2000)
    assert filt.pairs == 20_000
    assert np.all(np.abs(filt.ast2_arcsec - TABLE6_OCT27) < 1.0), filt.ast2_arcsec - TABLE6_OCT27
    # body coordinates: AST2 x_T = body -Z, y_T = body Y, z_T = body X
    assert np.allclose(filt.body_arcsec, [TABLE6_OCT27[2], TABLE6_OCT27[1], -TABLE6_OCT27[0]], atol=1.0)


def test_filter_runs_only_while_both_trackers_are_valid():
    _, history = run(120, "outages = [[40.0, 80.0]]")
    pairs = np.array([h[0] for h in history])
    est = np.array([h[1] for h in history])
    assert pairs[39] == 400 and pairs[79] == 400 and pairs[-1] == 800    # no pair during the outage
    assert np.array_equal(est[40], est[79])                             # frozen meanwhile
    assert np.all(np.abs(est[-1] - TABLE6_OCT27) < 15.0)                # 800 pairs: sigma ~ 1.5"
