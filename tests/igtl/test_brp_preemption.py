"""STOP and EMERGENCY pre-empt everything and are obeyed in every phase (issue 19, cases 4 and 7).

Over the wire: the reader handles them before queued work and acknowledges them while a
target is still being planned (the plan is held on an event here, so the order is certain,
not timed). In the controller: STOP and MANUAL stop the operator's RETRACT_NEEDLE in
EMERGENCY; work read before a STOP is not carried out.
"""

import logging
import threading

import numpy as np
import pytest

pyigtl = pytest.importorskip("pyigtl")

import trusbot.uncertainty as uncertainty  # noqa: E402
from brp_harness import Rig, moving, ready_to_target, status  # noqa: E402
from test_brp_server import Nav, calibrated, to_image  # noqa: E402
from trusbot.igtl import BRPController, BRPServer, Phase, Status  # noqa: E402
from trusbot.twin import VirtualRobot, WallClock  # noqa: E402
from waiting import wait_until  # noqa: E402


def _inserted(rig):
    ready_to_target(rig)
    assert status(rig.target([5.0, 3.0, -195.0]), "TARGET").code == Status.OK
    rig.cmd("MOVE_TO_TARGET")
    assert rig.run_until("MOVE_TO_TARGET").code == Status.OK
    assert rig.twin.read_joints()[7] > 60.0


@pytest.mark.parametrize("command, code", [("STOP", Status.OK), ("MANUAL", Status.ACCESS_DENIED)])
def test_stop_and_manual_stop_the_retraction_in_emergency(command, code):
    """Case 4: during RETRACT_NEEDLE in EMERGENCY, STOP was refused (5) and the needle kept moving."""
    rig = Rig(seed=31)
    _inserted(rig)
    rig.cmd("EMERGENCY")
    assert status(rig.string("RETRACT_NEEDLE"), "ACK_RETRACT_NEEDLE").code == Status.OK
    rig.run(1.0)
    moving_at = rig.twin.read_joints()[7]
    assert rig.twin.is_moving() and 0 < moving_at < 90
    out = rig.cmd(command)
    assert status(out, command).code == code
    assert status(out, "RETRACT_NEEDLE").code == Status.NOT_READY  # the awaited status: interrupted
    assert not rig.twin.is_moving()
    rig.run(5.0)
    assert rig.twin.read_joints()[7] == moving_at  # obeyed: the needle stays where it stopped
    assert rig.controller.phase is Phase.EMERGENCY  # and START_UP is still what leads on
    assert status(rig.cmd("TARGETING"), "TARGETING").code == Status.ACCESS_DENIED
    assert (status(rig.cmd("START_UP"), "START_UP") or rig.run_until("START_UP")).code == Status.OK


def test_work_read_before_a_stop_is_not_carried_out():
    rig = Rig(seed=32)
    ready_to_target(rig)
    assert status(rig.target([5.0, 3.0, -195.0]), "TARGET").code == Status.OK
    read = rig.controller.epoch
    rig.cmd("STOP")
    out = rig.controller.handle(pyigtl.StringMessage("MOVE_TO_TARGET", device_name="CMD_99"), epoch=read)
    assert [m.device_name for m in out] == ["ACK_99", "MOVE_TO_TARGET"]
    assert out[1].code == Status.NOT_READY and "pre-empted" in out[1].status_string
    rig.run(2.0)
    assert not rig.twin.is_moving() and rig.controller.phase is Phase.STOP
    asked = rig.controller.handle(pyigtl.StringMessage("", device_name="CURRENT_STATUS"), epoch=read)
    assert [m.device_name for m in asked] == ["STOP"]  # a query read before the STOP is answered


class _HeldPlan:
    """``plan_with_budget`` (what BRP plans a target with, as the CLI and the demo do) that waits
    for the test's release: a target being planned, for as long as needed."""

    def __init__(self):
        self.entered, self.release = threading.Event(), threading.Event()
        self.real = uncertainty.plan_with_budget

    def __call__(self, *args, **kwargs):
        self.entered.set()
        self.release.wait(10.0)
        return self.real(*args, **kwargs)


@pytest.mark.parametrize("urgent", ["EMERGENCY", "STOP"])
def test_an_urgent_command_is_acknowledged_and_obeyed_while_a_target_is_planned(monkeypatch, urgent):
    """Case 7: the first TGT_ blocked the controller 5-6 s; EMERGENCY's ACK came 4.86 s late."""
    held = _HeldPlan()
    monkeypatch.setattr(uncertainty, "plan_with_budget", held)
    robot = VirtualRobot(scenario="ideal", rng=5, clock=WallClock(speed=400.0))
    controller = BRPController(robot)
    held.release.set()  # the server's warm-up plans too
    with BRPServer(controller, port=0, tick_s=0.005) as server:
        nav = Nav(server.port)
        try:
            calibrated(nav)
            held.release.clear()
            held.entered.clear()
            T = np.eye(4)
            T[:3, 3] = to_image([6.0, 4.0, -195.0])
            nav.n += 1
            nav.send(pyigtl.TransformMessage(T, device_name=f"TGT_{nav.n}"))
            assert held.entered.wait(5.0)  # the target is being planned, and stays so
            nav.n += 1
            nav.send(pyigtl.StringMessage(urgent, device_name=f"CMD_{nav.n}"))
            assert nav.wait(f"ACK_{nav.n}").string == urgent  # while the plan is held
            assert nav.wait(urgent).code == Status.OK
            assert not held.release.is_set() and controller.phase is Phase(urgent)
            assert robot.estop_latched == (urgent == "EMERGENCY")
            held.release.set()
            told = nav.wait("TARGET")
            assert told.code == Status.NOT_READY and "send the target again" in told.status_string
            assert controller.plan is None
        finally:
            held.release.set()
            nav.close()


def test_the_server_warms_the_planner_before_it_listens(monkeypatch):
    """The first TGT_ waited for the tip-error budget's imports (scipy.stats): done at start."""
    calls = []
    controller = BRPController(VirtualRobot(rng=1))
    monkeypatch.setattr(controller, "warm_up", lambda: calls.append("warm"))
    with BRPServer(controller, port=0):
        assert calls == ["warm"]
    BRPController(VirtualRobot(rng=1)).warm_up()
    import sys
    assert "trusbot.uncertainty" in sys.modules


def test_the_urgent_path_stops_the_robot_before_it_takes_the_lock():
    """A poll (or an ADS request) holding the controller's lock does not delay the stop."""
    rig = moving(seed=33, run_s=1.0)
    assert rig.twin.is_moving()
    acks, done = [], threading.Event()
    with rig.controller.lock:  # the lock is busy elsewhere
        t = threading.Thread(target=lambda: (rig.controller.handle(
            pyigtl.StringMessage("STOP", device_name="CMD_77"), early=acks.extend), done.set()))
        t.start()
        wait_until(lambda: acks and not rig.twin.is_moving(), 5.0, "the ACK and the stop")
        assert not done.is_set()  # the state waits for the lock; the robot did not
    t.join(5.0)
    assert rig.controller.phase is Phase.STOP


def test_emergency_without_a_reachable_robot_is_acknowledged_and_latched_here(caplog):
    """Case 3: after a link drop EMERGENCY returned 18 without an ACK and the phase stayed."""
    from test_brp_safety import _LinkDown
    controller = BRPController(_LinkDown())
    acks = []
    with caplog.at_level(logging.ERROR, logger="trusbot.igtl"):
        out = controller.handle(pyigtl.StringMessage("EMERGENCY", device_name="CMD_5"), early=acks.extend)
    assert [a.device_name for a in acks] == ["ACK_5"]
    assert controller.phase is Phase.EMERGENCY
    told = status(out, "EMERGENCY")
    assert told.code == Status.HARDWARE_FAILURE and "did not confirm" in told.status_string
