"""A calibration file's uncertainty values are checked before they are used (DESIGN §9).

``meta.std``, ``meta.pose_jackknife_std`` and ``meta.covariance`` come from the file
unchecked by the reader; :meth:`CalibrationUncertainty.from_calibration` must refuse
a NaN, a negative sd or a value that is no number with a ConfigError (not a ValueError
traceback, not a NaN budget, not a negative sd squared into a plausible variance).
"""

from __future__ import annotations

import numpy as np
import pytest

from trusbot.errors import ConfigError
from trusbot.params import Calibration
from trusbot.uncertainty.sources import ALL_PARTS, CalibrationUncertainty

NAMES = ALL_PARTS["top"]
COV = (np.eye(len(NAMES)) * 1e-6).tolist()


@pytest.mark.parametrize("meta", [
    pytest.param({"covariance": {"top": COV},
                  "pose_jackknife_std": {"top": {n: float("nan") for n in NAMES}}}, id="jackknife-nan"),
    pytest.param({"covariance": {"top": COV},
                  "pose_jackknife_std": {"top": dict.fromkeys(NAMES, -1.0)}}, id="jackknife-negative"),
    pytest.param({"covariance": {"top": COV},
                  "pose_jackknife_std": {"top": dict.fromkeys(NAMES, "abc")}}, id="jackknife-string"),
    pytest.param({"std": {"top": dict.fromkeys(NAMES, -0.1)}}, id="std-negative"),
    pytest.param({"std": {"top": dict.fromkeys(NAMES, "abc")}}, id="std-string"),
    pytest.param({"covariance": {"top": "abc"}}, id="covariance-string"),
    pytest.param({"covariance": {"top": [[1.0], [1.0, 2.0]]}}, id="covariance-ragged"),
])
def test_bad_uncertainty_values_refused(meta):
    with pytest.raises(ConfigError, match="top"):
        CalibrationUncertainty.from_calibration(Calibration(meta=meta))


def test_valid_values_still_load():
    meta = {"covariance": {"top": COV}, "pose_jackknife_std": {"top": dict.fromkeys(NAMES, 0.002)},
            "std": {"bottom": dict.fromkeys(NAMES, 0.0)}}
    u = CalibrationUncertainty.from_calibration(Calibration(meta=meta))
    assert np.allclose(u.parts["top"].jackknife_sd, 2e-3)
    assert np.allclose(u.parts["bottom"].covariance, 0.0)
