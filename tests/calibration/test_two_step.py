import pytest

from trusbot import AssemblyErrors, Calibration, StageErrors
from trusbot.calibration import CalibrationResult, with_result


def _result(parameters) -> CalibrationResult:
    return CalibrationResult(x=parameters.as_array(), fun=0.25, nfev=1, nit=1, success=True, message="",
                             method="lm", parameters=parameters, initial_error_mm=1.0,
                             average_error_mm=0.5, seconds=0.0, std={"x": 0.1})


def test_with_result_puts_each_part_in_its_place():
    top, asm = StageErrors(dr=0.3), AssemblyErrors(dz_t=-0.2)
    cal = with_result(with_result(Calibration(), "top", _result(top)), "assembly", _result(asm))
    assert cal.top == top and cal.bottom == StageErrors() and cal.assembly == asm
    assert cal.meta["method"] == {"top": "lm", "assembly": "lm"}
    assert set(cal.meta["std"]) == {"top", "assembly"}


@pytest.mark.parametrize("part,parameters,match", [
    ("assembly", StageErrors(dr=0.3), "needs a calibrate_assembly result, got StageErrors"),
    ("bottom", AssemblyErrors(dz_t=0.1), "needs a calibrate_stage result, got AssemblyErrors"),
])
def test_with_result_refuses_a_result_of_the_other_kind(part, parameters, match):
    with pytest.raises(TypeError, match=match):
        with_result(Calibration(), part, _result(parameters))
