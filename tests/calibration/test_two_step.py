"""The paper's two calibration steps: both stages, then the assembly with the stages fixed."""

import numpy as np
import pytest

from trusbot.calibration import CalibrationOptions, calibrate_two_step


def test_two_step_map_recovers_the_twins_errors_within_three_sigma(ideal):
    res = calibrate_two_step(ideal.top, ideal.bottom, ideal.assembly, "map", options=CalibrationOptions())
    truth = ideal.truth
    for name, result in (("top", res.top), ("bottom", res.bottom)):
        assert res.calibration.stage(name) == result.parameters
        for p in ("dx", "dy"):
            found, true = getattr(result.parameters, p), getattr(truth.stage(name), p)
            assert abs(found - true) <= 3 * result.std[p] + 1e-3, (name, p)
    found = res.calibration.assembly.as_array()
    true = truth.assembly.as_array()
    sd = np.array([res.assembly.std[n] for n in truth.assembly.as_dict()])
    assert np.all(np.abs(found - true) <= 3 * sd + 0.05)
    assert res.assembly.average_error_mm < res.assembly.initial_error_mm


def test_two_step_keeps_each_parts_method_and_spread_in_the_calibration(ideal):
    res = calibrate_two_step(ideal.top, ideal.bottom, ideal.assembly, "map")
    meta = res.calibration.meta
    assert meta["method"] == {"top": "map", "bottom": "map", "assembly": "map"}
    assert set(meta["std"]) == {"top", "bottom", "assembly"}


def test_with_result_refuses_an_unknown_part_name(ideal):
    from trusbot.calibration import calibrate_stage
    from trusbot.calibration.two_step import with_result
    from trusbot.errors import ConfigError
    from trusbot.params import Calibration
    result = calibrate_stage(ideal.top, "map")
    base = Calibration()
    assert with_result(base, "top", result).top == result.parameters
    with pytest.raises(ConfigError, match="unknown part 'tpo': expected one of top, bottom, assembly, probe, needle"):
        with_result(base, "tpo", result)
