"""trusbot's own exceptions: no bare ValueError is raised; bad arguments name their class."""

import ast
from pathlib import Path

import numpy as np
import pytest

import trusbot
from trusbot import ConfigError, ShapeError, TrusbotError
from trusbot.calibration.pso import PSOOptions, pso
from trusbot.io import measurement_tags
from trusbot.kinematics.assembly import stage_end_points
from trusbot.kinematics.robot import joints_from_mapping
from trusbot.kinematics.stage_fk import stage_fk
from trusbot.kinematics.stage_ik import stage_ik

SRC = Path(trusbot.__file__).parent


def _bare_value_errors(path: Path) -> list[int]:
    lines = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Raise) and node.exc is not None:
            exc = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
            if isinstance(exc, ast.Name) and exc.id == "ValueError":
                lines.append(node.lineno)
    return lines


def test_no_module_raises_a_bare_value_error():
    found = {str(p.relative_to(SRC)): n for p in sorted(SRC.rglob("*.py")) if (n := _bare_value_errors(p))}
    assert found == {}, f"raise a class from trusbot.errors instead of ValueError: {found}"


def test_the_scan_finds_a_bare_value_error(tmp_path):
    path = tmp_path / "m.py"
    path.write_text("def f():\n    raise ValueError('x')\n\ndef g():\n    raise ConfigError('y')\n")
    assert _bare_value_errors(path) == [2]


def test_shape_error_is_a_config_error_and_still_a_value_error():
    assert issubclass(ShapeError, ConfigError) and issubclass(ShapeError, TrusbotError)
    assert issubclass(ShapeError, ValueError)


@pytest.mark.parametrize("call,cls,match", [
    (lambda: stage_fk(np.zeros(3)), ShapeError, "last axis of 2"),
    (lambda: stage_fk(np.zeros(2), errors=np.zeros(6)), ShapeError, "last axis of 7"),
    (lambda: stage_end_points(np.zeros(3)), ShapeError, "last axis of 4"),
    (lambda: stage_ik(np.zeros(3)), ShapeError, "last axis of 2"),
    (lambda: stage_ik(np.zeros(2), branch="left"), ConfigError, "branch must be"),
    (lambda: joints_from_mapping({}), ConfigError, "missing joints"),
    (lambda: measurement_tags("lens"), ConfigError, "kind must be"),
    (lambda: measurement_tags("stage", stage="middle"), ConfigError, "stage='top' or 'bottom'"),
    (lambda: PSOOptions(n_particles=1), ConfigError, "n_particles must be >= 2"),
    (lambda: pso(lambda X: X.sum(axis=1), (np.ones(2), np.zeros(2))), ConfigError, "upper > lower"),
])
def test_bad_arguments_raise_the_specific_class_with_the_same_message(call, cls, match):
    with pytest.raises(cls, match=match):
        call()
