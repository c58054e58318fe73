"""icd.geometry: the alignment matrices the FSW uses are exactly the scipy Rotations' matrices the
emulators use, and importing the FSW builds does not import scipy (its start-up)."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
from scipy.spatial.transform import Rotation

from icd import geometry


def test_alignment_matrices_are_the_rotations_matrices_bit_for_bit():
    assert set(geometry.TRACKER_ALIGNMENT_MATRICES) == set(geometry.TRACKER_ALIGNMENTS) == {"ast1", "ast2"}
    for name, rotation in geometry.TRACKER_ALIGNMENTS.items():
        assert np.array_equal(geometry.TRACKER_ALIGNMENT_MATRICES[name], rotation.as_matrix()), name
    assert np.array_equal(geometry.SUN_SENSOR_MATRIX, geometry.SUN_SENSOR_ALIGNMENT.as_matrix())
    # the documented geometry: AST1 boresight body +Z, AST2 body +X, Sun head boresight body -Y
    z = np.array([0.0, 0.0, 1.0])
    assert np.allclose(geometry.TRACKER_ALIGNMENTS["ast1"].apply(z), [0, 0, 1])
    assert np.allclose(geometry.TRACKER_ALIGNMENTS["ast2"].apply(z), [1, 0, 0])
    assert np.allclose(geometry.SUN_SENSOR_ALIGNMENT.apply(z), [0, -1, 0])
    assert geometry.TRACKER_ALIGNMENTS["ast2"].approx_equal(Rotation.from_euler("y", 90, degrees=True))


def test_the_fsw_builds_start_without_scipy():
    code = ("import sys, fsw_under_test.build47, fsw_under_test.build49, fsw_under_test.ours; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('scipy', 'matplotlib')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
