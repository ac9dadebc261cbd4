"""BRP NPOS_: Slicer's tracked needle tip acknowledged, taken as a detection, the plan corrected, safely."""

import numpy as np
import pyigtl
import pytest

from brp_harness import Rig, ready_to_target, status
from trusbot.igtl import Status
from trusbot.igtl.needle_feedback import NeedleFeedbackController
from trusbot.kinematics.robot import robot_fk
from trusbot.twin.imaging import rotation_from_rotvec

E = np.eye(4)
E[:3, :3] = rotation_from_rotvec([0.02, -0.01, 0.03])
E[:3, 3] = [12.0, -7.0, 30.0]  # image_from_base: the session's registration


@pytest.fixture
def rig():
    r = Rig(seed=3)
    r.controller = NeedleFeedbackController(r.driver)
    ready_to_target(r, E)
    return r


def _npos(rig, tip_base, rotation=np.eye(3)):
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = (E @ np.append(tip_base, 1.0))[:3]
    rig.n += 1
    return rig.send(pyigtl.TransformMessage(T, device_name=f"NPOS_{rig.n:06d}")), T


def _inserted(rig, target):
    assert status(rig.target(target, E), "TARGET").code == Status.OK
    rig.cmd("MOVE_TO_TARGET")
    assert rig.run_until("MOVE_TO_TARGET").code == Status.OK


def test_a_tracked_tip_is_acknowledged_and_moves_the_aim_against_the_deviation(rig):
    target = np.array([3.0, -2.0, -190.0])
    _inserted(rig, target)
    tip = robot_fk(rig.twin.read_joints(), rig.twin.geometry).needle_tip_mm
    seen = tip + np.array([2.0, -1.0, 0.0])  # the image shows the tip 2.2 mm off the line
    out, sent = _npos(rig, seen)
    ack = [m for m in out if m.device_name == f"ACK_{rig.n:06d}"]
    assert ack and ack[0].message_type == "TRANSFORM" and np.allclose(ack[0].matrix, sent)
    st = status(out, "NEEDLE_POSITION")
    assert st.code == Status.OK and "corrected" in st.status_string
    names = {m.device_name for m in out}
    assert {"REACHABLE_TARGET", "NEEDLE_TIP", "NEEDLE_TIP_95_MM"} <= names
    est = next(m for m in out if m.device_name == "NEEDLE_TIP").matrix
    est_base = np.linalg.solve(E, est[:, 3])[:3]
    assert np.linalg.norm(est_base - seen) < 0.5  # the prior (the budget) is wider than 0.5 mm
    radius = float(next(m for m in out if m.device_name == "NEEDLE_TIP_95_MM").string)
    assert 0 < radius < 2.0
    shift = rig.controller.plan.target_mm - target
    assert np.linalg.norm(shift + np.array([2.0, -1.0, 0.0])) < 0.5
    # the next MOVE_TO_TARGET re-inserts: needle out first, no probe or positioner move with it in
    rig.cmd("MOVE_TO_TARGET")
    assert rig.run_until("MOVE_TO_TARGET").code == Status.OK
    assert rig.violations == []
    final = robot_fk(rig.twin.read_joints(), rig.twin.geometry).needle_tip_mm
    assert np.linalg.norm(final - rig.controller.plan.target_mm) < 0.05


def test_tips_not_to_believe_are_refused_with_the_reason(rig):
    out, _ = _npos(rig, np.zeros(3))
    assert status(out, "NEEDLE_POSITION").code == Status.NOT_READY  # no target yet
    _inserted(rig, np.array([0.0, 0.0, -195.0]))
    tip = robot_fk(rig.twin.read_joints(), rig.twin.geometry).needle_tip_mm
    out, _ = _npos(rig, tip, rotation_from_rotvec([0.0, 0.1, 0.0]))
    assert status(out, "NEEDLE_POSITION").code == Status.CONFIG_ERROR
    assert "identity" in status(out, "NEEDLE_POSITION").status_string
    out, _ = _npos(rig, tip + [0.0, 30.0, 0.0])
    st = status(out, "NEEDLE_POSITION")
    assert st.code == Status.CONFIG_ERROR and "not believed" in st.status_string
    assert rig.controller.plan.target_mm == pytest.approx([0.0, 0.0, -195.0], abs=1e-5)  # nothing changed


def test_a_new_session_forgets_the_tracked_tip(rig):
    _inserted(rig, np.array([0.0, 0.0, -195.0]))
    tip = robot_fk(rig.twin.read_joints(), rig.twin.geometry).needle_tip_mm
    _npos(rig, tip + [1.0, 0.0, 0.0])
    rig.controller.end_session("test")
    assert rig.controller._tip is None and rig.controller.plan is None


def test_an_encoder_reading_not_believed_while_npos_is_handled_stops_motion_first(rig, monkeypatch):
    # a fault the NPOS_ path detects (NaN encoders) is a detected fault: motion stops, then it is said
    _inserted(rig, np.array([0.0, 0.0, -195.0]))
    assert status(rig.target(np.array([4.0, 2.0, -195.0]), E), "TARGET").code == Status.OK
    rig.cmd("MOVE_TO_TARGET")
    rig.run(1.0)
    assert rig.twin.is_moving()
    monkeypatch.setattr(rig.controller.robot, "read_joints", lambda: np.full(8, np.nan))
    out, _ = _npos(rig, np.zeros(3))
    monkeypatch.undo()
    assert not rig.twin.is_moving()
    assert rig.controller._motion is None
    st = status(out, "NEEDLE_POSITION")
    assert st.code == Status.HARDWARE_FAILURE and "stopped" in st.status_string


def test_a_corrected_plan_carries_its_own_arrival_tolerance_of_the_tip(rig):
    # MOVE_TO_TARGET's last check (the tip by the encoders at the plan's target) must use the
    # tolerance of the plan it moves to, not the one of the plan the correction replaced
    from trusbot.igtl.brp import tip_tolerance_mm
    _inserted(rig, np.array([3.0, -2.0, -190.0]))
    tip = robot_fk(rig.twin.read_joints(), rig.twin.geometry).needle_tip_mm
    out, _ = _npos(rig, tip + np.array([6.0, -4.0, 0.0]))
    c = rig.controller
    assert "corrected" in status(out, "NEEDLE_POSITION").status_string
    expected = tip_tolerance_mm(c.plan.joints, c.resolution, c.geometry, c.calibration)
    assert c.tip_tolerance_mm == pytest.approx(expected, rel=1e-9)
