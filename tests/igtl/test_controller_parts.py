"""The BRP controller's shared parts have one public home: no igtl module borrows another's private names."""

import ast
from pathlib import Path

import numpy as np
import pytest

import trusbot
from trusbot.igtl.controller_parts import ControllerFault, format_vector, needle_pose

IGTL = Path(trusbot.__file__).parent / "igtl"


def test_no_igtl_module_imports_a_private_name_of_another():
    # before, needle_feedback took brp's _fmt, _Fault and _needle_frame
    borrowed = [f"{path.name}: from {node.module} import {a.name}"
                for path in sorted(IGTL.glob("*.py"))
                for node in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
                if isinstance(node, ast.ImportFrom) for a in node.names if a.name.startswith("_")]
    assert borrowed == []


@pytest.mark.parametrize("axis", [[0.0, 0.0, -1.0], [0.2, -0.1, -0.97], [0.0, 3.0, -4.0]])
def test_needle_pose_is_a_rigid_pose_on_the_axis_at_the_tip(axis):
    T = needle_pose(np.array([1.0, -2.0, -190.0]), np.array(axis))
    R = T[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(T[:3, 2], np.array(axis) / np.linalg.norm(axis)) and np.allclose(T[:3, 3], [1, -2, -190])
    assert np.allclose(T[3], [0, 0, 0, 1])


def test_format_vector_and_the_fault_class():
    assert format_vector(np.array([[1.0, 2.0], [3.0, -4.25]])) == "(1.000, 2.000, 3.000, -4.250)"
    assert issubclass(ControllerFault, Exception)
    from trusbot.igtl import brp, needle_feedback
    assert brp.ControllerFault is ControllerFault and needle_feedback.ControllerFault is ControllerFault
