"""Build 4.7 with one modelling choice changed, run as an external FSW (docs/FIGS_2_3.md):

    hil run profiles/ea_80h.toml --duration 12000 --fsw external \\
        --fsw-cmd "python3 bench/build47_variants.py no-bridge-noise"

  no-bridge-noise  the bridged intervals' tracker-rate noise is not added as process noise
  lost-angles      no tracker-rate bridging: the rejected samples' angle is lost

Experiments, not builds: each patches one method of fsw_under_test's Build 4.7 and then runs
its runtime, so everything else (IMU processing, control task, wire) is the shipped build's.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from fsw_under_test import build47  # noqa: E402
from fsw_under_test.attitude.build47_flaws import Build47Estimator  # noqa: E402
from fsw_under_test.attitude.estimator import AttitudeEstimator  # noqa: E402
from fsw_under_test.runtime import fsw_params, main  # noqa: E402


def _no_tracker_rates(history, mets):
    return np.full((len(mets), 3), np.nan), np.full((len(mets), 3, 3), np.nan)


VARIANTS = {
    "no-bridge-noise": lambda: setattr(Build47Estimator, "_propagate", AttitudeEstimator._propagate),
    "lost-angles": lambda: setattr(Build47Estimator, "tracker_rates_at", staticmethod(_no_tracker_rates)),
}

if __name__ == "__main__":
    if len(sys.argv) != 2 or sys.argv[1] not in VARIANTS:
        sys.exit(f"usage: {sys.argv[0]} {{{'|'.join(VARIANTS)}}}")
    VARIANTS[sys.argv[1]]()
    main(build47.from_params(fsw_params()))
