"""BRP controller safety: homing and the needle, sessions, quantisation, positions before homing."""

import ast
import logging
import math
from pathlib import Path

import numpy as np
import pytest

pyigtl = pytest.importorskip("pyigtl")

from brp_harness import Rig, ready_to_target, status  # noqa: E402
from trusbot.errors import DriverConnectionError  # noqa: E402
from trusbot.igtl import BRPController, Phase, Status  # noqa: E402
from trusbot.kinematics.robot import robot_fk  # noqa: E402
from trusbot.kinematics.stage_fk import stage_fk  # noqa: E402
from trusbot.params import RobotGeometry  # noqa: E402
from trusbot.planning import plan  # noqa: E402
from trusbot.twin import VirtualRobot  # noqa: E402


def inserted(rig, target=(5.0, 3.0, -195.0)):
    ready_to_target(rig)
    assert status(rig.target(target), "TARGET").code == Status.OK
    assert status(rig.cmd("MOVE_TO_TARGET"), "MOVE_TO_TARGET") is None
    assert rig.run_until("MOVE_TO_TARGET").code == Status.OK
    assert rig.twin.read_joints()[7] > 60.0


def tip(rig):
    pose = robot_fk(rig.twin.read_joints(), rig.twin.geometry)
    return pose.needle_tip_mm


def test_stop_then_start_up_with_the_needle_in_retracts_it_before_anything_else_moves():
    """The issue's case: the tip jumped from (5, 3, -195) to (0, -17, -130) with the needle in."""
    rig = Rig(seed=3)
    inserted(rig)
    np.testing.assert_allclose(tip(rig), [5.0, 3.0, -195.0], atol=1e-2)
    assert status(rig.cmd("STOP"), "STOP").code == Status.OK
    start = len(rig.readings)
    out = rig.cmd("START_UP")
    assert (status(out, "START_UP") or rig.run_until("START_UP")).code == Status.OK
    homing = np.array(rig.readings[start - 1:])
    assert rig.violations == []
    inserted_rows = homing[homing[:, 7] > 0]
    np.testing.assert_array_equal(inserted_rows[:, :6], np.broadcast_to(homing[0, :6], inserted_rows[:, :6].shape))
    assert rig.twin.homed and rig.twin.read_joints()[7] == 0.0


def test_retract_needle_after_an_emergency_stop_resets_and_moves_the_needle_alone():
    rig = Rig(seed=4)
    inserted(rig)
    assert status(rig.cmd("EMERGENCY"), "EMERGENCY").code == Status.OK
    before = rig.twin.read_joints()
    assert status(rig.string("RETRACT_NEEDLE"), "ACK_RETRACT_NEEDLE").code == Status.OK
    assert rig.run_until("RETRACT_NEEDLE").code == Status.OK
    after = rig.twin.read_joints()
    assert after[7] == 0.0
    np.testing.assert_array_equal(after[:7], before[:7])
    assert rig.controller.phase is Phase.EMERGENCY and not rig.twin.estop_latched
    assert status(rig.cmd("MOVE_TO_TARGET"), "MOVE_TO_TARGET").code == Status.ACCESS_DENIED
    assert (status(rig.cmd("START_UP"), "START_UP") or rig.run_until("START_UP")).code == Status.OK
    assert rig.violations == []


def test_retract_needle_with_a_drive_fault_is_refused_until_emergency():
    rig = Rig(seed=5)
    inserted(rig)
    rig.twin.inject_fault("needle drive overcurrent")
    refused = status(rig.string("RETRACT_NEEDLE"), "ACK_RETRACT_NEEDLE")
    assert refused.code == Status.HARDWARE_FAILURE and "EMERGENCY" in refused.status_string
    rig.cmd("EMERGENCY")
    assert status(rig.string("RETRACT_NEEDLE"), "ACK_RETRACT_NEEDLE").code == Status.OK
    assert rig.run_until("RETRACT_NEEDLE").code == Status.OK and rig.twin.read_joints()[7] == 0.0


def test_homing_failure_over_brp_is_reported_with_18():
    rig = Rig(seed=6)
    rig.twin.break_switch("theta_b2_rad")
    out = rig.cmd("START_UP")
    failed = status(out, "START_UP") or rig.run_until("START_UP")
    assert failed.code == Status.HARDWARE_FAILURE and "theta_b2_rad switch never tripped" in failed.status_string


@pytest.mark.parametrize("seed", range(40))
def test_position_before_homing_says_not_homed_and_never_sends_nan(seed):
    rig = Rig(seed=seed)
    out = rig.string("CURRENT_POSITION")
    assert [m.message_type for m in out] == ["STATUS"]
    assert out[0].code == Status.NOT_READY and "not homed" in out[0].status_string
    assert rig.violations == []


def test_a_new_target_during_a_move_is_refused_busy_and_the_move_completes():
    rig = Rig(seed=7)
    ready_to_target(rig)
    assert status(rig.target([10.0, -8.0, -200.0]), "TARGET").code == Status.OK
    planned = rig.controller.plan.joints
    rig.cmd("MOVE_TO_TARGET")
    rig.run(0.5)
    busy = status(rig.target([-5.0, 5.0, -190.0]), "TARGET")
    assert busy.code == Status.BUSY
    assert rig.run_until("MOVE_TO_TARGET").code == Status.OK
    np.testing.assert_allclose(rig.twin.read_joints(), planned, atol=1e-3)


def test_end_of_session_stops_motion_and_forgets_registration_and_target():
    rig = Rig(seed=8)
    ready_to_target(rig)
    rig.target([10.0, -8.0, -200.0])
    rig.cmd("MOVE_TO_TARGET")
    rig.run(0.5)
    assert rig.twin.is_moving()
    rig.controller.end_session("test")
    assert not rig.twin.is_moving()
    c = rig.controller
    assert (c.phase, c.image_from_base, c.plan) == (Phase.UNDEFINED, None, None)
    assert status(rig.cmd("TARGETING"), "TARGETING").code == Status.ACCESS_DENIED
    q = rig.twin.read_joints()
    rig.run(5.0)
    np.testing.assert_array_equal(rig.twin.read_joints(), q)


_ON_BRANCH = [0.3, 0.3 + math.radians(49.0)] * 2  # both stages on the ρ > 0 branch


def _limit_targets(n, seed=0):
    """Base-frame targets whose plan, rounded to the nearest encoder counts, is beyond Δ = 50°.

    Their planned Δ lies less than one count below the limit (30° is an exact
    multiple of the encoder count, 50° is not: 49493.33 counts). They lie on the
    ρ > 0 branch, which a robot already there keeps (the planner takes the branch
    nearest to the present joints).
    """
    geometry = RobotGeometry()
    res = VirtualRobot().drive.resolution()
    rng = np.random.default_rng(seed)
    hi = geometry.top.delta_limits_rad[1]
    current = np.zeros(8)
    current[2:6] = _ON_BRANCH
    out = []
    while len(out) < n:
        theta1 = rng.uniform(-0.2, 0.8)
        xy = stage_fk(np.array([theta1, theta1 + hi - rng.uniform(0, res[2])]), geometry.top)
        target = [xy[0], xy[1], rng.uniform(-215.0, -185.0)]
        counts = np.round(plan(target, current=current).joints / res)
        if (counts[3] - counts[2]) * res[2] > hi + 1e-12:
            out.append(target)
    return out


def test_planned_moves_at_the_delta_limits_always_complete_over_brp():
    """The issue: 7 of 180 MOVE_TO_TARGET runs stopped after aligning ("delta_top_rad = 50.001°")."""
    rig = Rig(seed=9)
    ready_to_target(rig)
    q = rig.twin.read_joints()
    q[2:6] = _ON_BRANCH  # the operator put the stages on the ρ > 0 branch
    rig.twin.move_joints(q)
    rig.last = rig.twin.read_joints()
    hi = RobotGeometry().top.delta_limits_rad[1]
    for p in _limit_targets(20):
        assert status(rig.target(p), "TARGET").code == Status.OK
        assert 0 < hi - rig.controller.plan.joints[3] + rig.controller.plan.joints[2] < 2e-5
        rig.cmd("MOVE_TO_TARGET")
        result = rig.run_until("MOVE_TO_TARGET")
        assert result.code == Status.OK, result.status_string
        rig.cmd("TARGETING")
    assert rig.violations == []


def test_log_reconstructs_a_session(caplog):
    rig = Rig(seed=10)
    with caplog.at_level(logging.INFO, logger="trusbot.igtl"):
        ready_to_target(rig)
        rig.target([60.0, 0.0, -190.0])
        rig.target([5.0, 3.0, -195.0])
        rig.cmd("MOVE_TO_TARGET")
        rig.run_until("MOVE_TO_TARGET")
        rig.cmd("PLANNING")                                    # not allowed from MOVE_TO_TARGET
        rig.controller.end_session("test")
    text = caplog.text
    for expected in ("phase UNDEFINED -> START_UP", "homing done", "phase CALIBRATION -> TARGETING",
                     "registration CLB_", "target TGT_", "refused: ", "planned joints",
                     "MOVE_TO_TARGET started", "step align", "step insert", "move done",
                     "refused phase MOVE_TO_TARGET -> PLANNING", "session ended (test)"):
        assert expected in text, expected
    assert all(r.levelno >= logging.INFO for r in caplog.records)


class _LinkDown:
    """A driver whose link to the controller is gone: every call raises."""

    geometry = RobotGeometry()
    homed = True
    estop_latched = False
    fault = None

    def __getattr__(self, name):
        def fail(*args, **kwargs):
            raise DriverConnectionError("ADS link lost (error 1861)")
        return fail


def test_driver_errors_become_status_replies_not_exceptions():
    controller = BRPController(_LinkDown())
    for message in (pyigtl.StringMessage("START_UP", device_name="CMD_1"),
                    pyigtl.StringMessage("", device_name="CURRENT_POSITION"),
                    pyigtl.StringMessage("", device_name="RETRACT_NEEDLE")):
        out = controller.handle(message)
        assert out and out[-1].code == Status.HARDWARE_FAILURE and "1861" in out[-1].status_string
    controller._motion = "move"
    out = controller.tick(0.1)
    assert out[-1].code == Status.HARDWARE_FAILURE


def test_brp_imports_nothing_from_the_twin_and_never_advances_time():
    source = Path(__file__).parents[2] / "src/trusbot/igtl/brp.py"
    tree = ast.parse(source.read_text())
    modules = [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    modules += [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    assert not [m for m in modules if "twin" in m], modules
    assert "advance" not in {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}


@pytest.mark.parametrize("interrupt", ["STOP", "EMERGENCY", "RETRACT_NEEDLE", "heartbeat"])
def test_an_interrupted_sequence_gets_its_awaited_status(interrupt):
    """A navigator waiting for START_UP (homing) or MOVE_TO_TARGET is told when it will not come."""
    for awaited in ("START_UP", "MOVE_TO_TARGET"):
        rig = Rig(seed=11)
        if awaited == "MOVE_TO_TARGET":
            ready_to_target(rig)
            rig.target([10.0, -8.0, -200.0])
        rig.cmd(awaited)
        rig.run(0.3)
        assert rig.controller._motion is not None
        if interrupt == "RETRACT_NEEDLE":
            out = rig.string("RETRACT_NEEDLE")
        elif interrupt == "heartbeat":
            rig.controller.link_lost()
            out = rig.controller.tick(0.01)
        else:
            out = rig.cmd(interrupt)
        told = status(out, awaited)
        assert told is not None and told.code == Status.NOT_READY and "interrupted" in told.status_string
        assert out.index(told) == 0  # before the replies to the interrupting command
