"""The simulated PLC's task, cycled by hand: what a busy machine does to it (no threads, no sockets).

On a loaded machine two cycles of the PLC task may lie seconds apart. The time since the last
cycle belongs to the commands that ran then: a command that arrives in a starved cycle starts
there and moves in the cycles after it, reporting its expected duration when acknowledged and
its done flag no earlier than a cycle later, as a real PLC's task does (test_ads_driver's
home-then-move failed so under load: duration 0.0; a drive fault injected for half-way through
homing never struck when the starved cycle carried the whole homing out).
"""

import pytest

pytest.importorskip("pyads")

from trusbot.drivers.plc_interface import Command, name
from trusbot.sim.plc import SimulatedPlc
from trusbot.twin.robot import VirtualRobot


def _cycles(plc, now, until, limit=20000):
    """Cycle ``plc`` every 5 ms from ``now`` until ``until()`` holds (at most ``limit`` cycles);
    the time reached."""
    for _ in range(limit):
        now += 0.005
        plc._cycle(now, 0.005)
        if until():
            break
    return now


def test_a_move_that_ends_within_its_first_cycle_reports_its_duration_and_ends_a_cycle_later():
    plc = SimulatedPlc(VirtualRobot(rng=3), time_scale=20.0)  # not started: its cycles are called here
    try:
        robot, t = plc.robot, plc.table
        robot.home()
        q = robot.read_joints()
        q[2:4] += 0.3
        t.set(name("aTargetPos"), [float(v) for v in q])
        t.set(name("nCmdWord"), int(Command.MOVE))
        t.set(name("nCmdId"), 1)
        plc._cycle(100.0, 60.0)  # a minute since the last cycle, before the command arrived
        assert t.get(name("nAckId")) == 1 and not t.get(name("bError"))
        assert t.get(name("fExpectedDurationS")) > 0 and t.get(name("bBusy")) and not t.get(name("bDone"))
        assert robot.is_moving()  # the minute was not spent on this move
        _cycles(plc, 100.0, lambda: t.get(name("bDone")), 2000)
        assert t.get(name("bDone")) and not t.get(name("bBusy"))
        assert t.get(name("fExpectedDurationS")) > 0  # the time it took, counted from its start
    finally:
        plc.close()


def test_a_drive_fault_for_half_way_through_homing_strikes_after_a_starved_cycle():
    """Before: the starved cycle that took the HOME command advanced the twin by its whole gap, the
    homing ended there, and the fault injected for half-way never struck (test_a_drive_fault_during_homing
    failed under load)."""
    plc = SimulatedPlc(VirtualRobot(rng=4), time_scale=20.0)
    try:
        t = plc.table
        plc.inject("drive_fault", axis=3)
        t.set(name("nCmdWord"), int(Command.HOME))
        t.set(name("nAxisMask"), 0xFF)
        t.set(name("nCmdId"), 1)
        plc._cycle(100.0, 60.0)
        _cycles(plc, 100.0, lambda: t.get(name("bDone")) or t.get(name("bError")))
        assert t.get(name("bError")) and not t.get(name("bDone"))
        assert "axis 3" in t.get(name("sErrorText")) and "homing" in t.get(name("sErrorText"))
        assert not plc.robot.homed
    finally:
        plc.close()


@pytest.mark.parametrize("kind", ["python", "st"])
def test_a_drive_fault_for_half_way_through_a_move_strikes_half_way_after_a_starved_cycle(kind):
    """Before: a cycle starved for longer than the move (at 20x a 1-rad move takes 62 ms of wall
    time) advanced the twin past its end, and the fault armed for half-way struck a robot already
    at its target (test_drive_fault_during_a_move failed so under load). Now the twin's time stops
    at the strike point: the axes halt half-way whatever the gap between cycles."""
    if kind == "st":
        pytest.importorskip("blark")
    from trusbot.sim import make_plc
    plc = make_plc(kind, VirtualRobot(rng=3), time_scale=20.0)  # not started: its cycles are called here
    try:
        robot, t = plc.robot, plc.table
        t.set(name("nAxisMask"), 0xFF)
        t.set(name("nCmdWord"), int(Command.HOME))  # homed by the program itself (the ST PLC's NC)
        t.set(name("nCmdId"), t.get(name("nAckId")) + 1)
        now = _cycles(plc, 100.0, lambda: t.get(name("bDone")))
        assert robot.homed and not t.get(name("bError")), t.get(name("sErrorText"))
        start = robot.read_joints()
        target = start.copy()
        target[2:4] += 1.0
        plc.inject("drive_fault", axis=3)
        t.set(name("aTargetPos"), [float(v) for v in target])
        t.set(name("nCmdWord"), int(Command.MOVE))
        t.set(name("nCmdId"), t.get(name("nAckId")) + 1)
        for dt in (0.005, 0.005, 60.0, 0.005, 0.005):  # the move starts, then a minute without a cycle
            now += dt
            plc._cycle(now, dt)
        assert t.get(name("bError")) and "axis 3" in t.get(name("sErrorText")), t.get(name("sErrorText"))
        q = robot.read_joints()
        assert not robot.is_moving() and abs(q[2] - start[2] - 0.5) < 0.05, q[2] - start[2]  # half-way
    finally:
        plc.close()
