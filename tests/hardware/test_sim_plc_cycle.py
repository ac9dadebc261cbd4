"""The simulated PLC's task, cycled by hand: what a busy machine does to it (no threads, no sockets).

On a loaded machine two cycles of the PLC task may lie seconds apart; the twin then covers a
whole move within the cycle that started it. The command must still report its expected
duration when acknowledged and its done flag a cycle later, as a real PLC's task does
(test_ads_driver's home-then-move failed so under load: duration 0.0).
"""

import pytest

pytest.importorskip("pyads")

from trusbot.drivers.plc_interface import Command, name
from trusbot.sim.plc import SimulatedPlc
from trusbot.twin.robot import VirtualRobot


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
        plc._cycle(100.0, 60.0)  # a minute since the last cycle: the twin's move ends within this one
        assert t.get(name("nAckId")) == 1 and not t.get(name("bError"))
        assert t.get(name("fExpectedDurationS")) > 0 and t.get(name("bBusy")) and not t.get(name("bDone"))
        plc._cycle(100.005, 0.005)
        assert t.get(name("bDone")) and not t.get(name("bBusy"))
        assert t.get(name("fExpectedDurationS")) > 0  # the time it took, counted from its start
    finally:
        plc.close()
