"""The insertion sequence: every step passes check_move, on any driver, in the one safe order."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trusbot import InterlockError, JointLimitError, RobotGeometry
from trusbot.errors import DriverLinkError, HardwareFault
from trusbot.insertion import execute_insertion, retract_needle
from trusbot.planning import plan
from trusbot.safety import check_move
from trusbot.twin import VirtualRobot

GEOMETRY = RobotGeometry()
RESOLUTION = np.array([1e-4, 1e-3, 1e-4, 1e-4, 1e-4, 1e-4, 1e-4, 1e-3])  # one count, rad or mm


class EncoderDriver:
    """A driver that checks each move as the twin does and reads back the nearest count."""

    def __init__(self, q, *, refuse: str | None = None) -> None:
        self.q = np.asarray(q, float)
        self.moves: list[np.ndarray] = []
        self.refuse = refuse

    def read_joints(self) -> np.ndarray:
        return self.q.copy()

    def move_joints(self, target, *, wait: bool = True) -> float:
        target = np.asarray(target, float)
        check_move(self.q, target, GEOMETRY, RESOLUTION)
        if self.refuse is not None and len(self.moves) == ("retract", "align", "insert").index(self.refuse):
            raise JointLimitError("needle_insertion_mm", 1.0, 0.0, 0.5, "mm")
        self.moves.append(target)
        # an encoder reads the nearest count, so held joints may end a fraction of a count off
        self.q = np.round(target / RESOLUTION) * RESOLUTION
        return float(len(self.moves))


def _in_limits(draw_lo_hi):
    return st.floats(*draw_lo_hi, allow_nan=False)


@st.composite
def joints(draw, inserted=None):
    g = GEOMETRY
    t1 = draw(st.floats(-math.pi, math.pi))
    b1 = draw(st.floats(-math.pi, math.pi))
    dt = draw(_in_limits(g.top.delta_limits_rad))
    db = draw(_in_limits(g.bottom.delta_limits_rad))
    depth = draw(_in_limits(g.needle.insertion_limits_mm)) if inserted is None else inserted
    return np.array([draw(_in_limits(g.probe.rotation_limits_rad)),
                     draw(_in_limits(g.probe.translation_limits_mm)), t1, t1 + dt, b1, b1 + db,
                     draw(_in_limits(g.needle.rotation_limits_rad)), depth])


@settings(max_examples=200, deadline=None)
@given(current=joints(), target=joints())
def test_every_step_of_the_sequence_passes_check_move(current, target):
    start = np.round(current / RESOLUTION) * RESOLUTION
    driver = EncoderDriver(start)
    steps = []
    execute_insertion(driver, target, on_step=lambda name, q: steps.append(name))
    assert steps == ["retract", "align", "insert"]
    retract, align, insert = driver.moves
    assert retract[7] == 0.0 and np.array_equal(retract[:7], start[:7])  # the needle comes out first
    assert align[7] == 0.0
    np.testing.assert_allclose(align[:7], target[:7], atol=1e-12)
    assert insert[7] == target[7] and insert[6] == target[6]
    # the insert moves the needle only: the rest is held where the alignment left it
    np.testing.assert_array_equal(insert[:6], np.round(align[:6] / RESOLUTION[:6]) * RESOLUTION[:6])


def test_moving_straight_to_the_target_with_the_needle_in_is_refused():
    current = np.array([0, 40.0, 0, math.radians(40), 0, math.radians(40), 0, 30.0])
    target = current.copy()
    target[2] += 0.05
    with pytest.raises(InterlockError, match="retract first"):
        check_move(current, target, GEOMETRY, RESOLUTION)
    driver = EncoderDriver(current)
    execute_insertion(driver, target)  # the sequence does it
    assert len(driver.moves) == 3


def test_a_refused_step_stops_the_sequence():
    driver = EncoderDriver(np.array([0, 40.0, 0, math.radians(40), 0, math.radians(40), 0, 10.0]),
                           refuse="align")
    with pytest.raises(JointLimitError):
        execute_insertion(driver, driver.read_joints())
    assert len(driver.moves) == 1  # retracted, nothing after the refusal


def test_on_the_twin_the_tip_reaches_the_planned_target():
    robot = VirtualRobot(GEOMETRY, scenario="ideal", rng=0)
    robot.home()
    p = plan([3.0, 4.0, -200.0], entry=[0.0, 0.0, GEOMETRY.insertion_plane_z_mm], current=robot.read_joints())
    seconds = execute_insertion(robot, p.joints)
    assert list(seconds) == ["retract", "align", "insert"] and seconds["insert"] > 0
    np.testing.assert_allclose(robot.read_joints(), p.joints, atol=1e-3)


class StuckNeedle(EncoderDriver):
    """Says a move arrived, but its needle encoder stays ``stuck_mm`` out."""

    def __init__(self, q, stuck_mm: float) -> None:
        super().__init__(q)
        self.stuck_mm, self.stopped = stuck_mm, 0

    def read_joints(self) -> np.ndarray:
        q = self.q.copy()
        if self.moves:
            q[7] += self.stuck_mm
        return q

    def stop(self) -> None:
        self.stopped += 1


def test_retract_needle_moves_the_needle_alone_to_zero():
    start = plan([4.0, -3.0, -190.0]).joints
    driver = EncoderDriver(start)
    assert retract_needle(driver) == 1.0
    (move,) = driver.moves
    np.testing.assert_array_equal(move[:7], start[:7])   # the rest held where it read
    assert move[7] == 0.0 and start[7] > 10.0


def test_retract_needle_that_does_not_arrive_stops_and_raises():
    driver = StuckNeedle(plan([4.0, -3.0, -190.0]).joints, stuck_mm=0.002)  # two counts out
    with pytest.raises(HardwareFault, match="encoders read 0.002 mm: it counts as inserted"):
        retract_needle(driver)
    assert driver.stopped == 1
    within = StuckNeedle(plan([4.0, -3.0, -190.0]).joints, stuck_mm=-0.004)  # behind the stop: retracted
    retract_needle(within)
    assert within.stopped == 0


def test_the_sequence_retracts_through_retract_needle_and_never_aligns_a_needle_still_in():
    # before, execute_insertion moved the needle out without reading it back: a stuck needle went on to the align
    driver = StuckNeedle(plan([4.0, -3.0, -190.0]).joints, stuck_mm=0.5)
    target = plan([-6.0, 5.0, -185.0]).joints
    with pytest.raises(HardwareFault, match="counts as inserted; robot stopped"):
        execute_insertion(driver, target)
    assert len(driver.moves) == 1 and driver.moves[0][7] == 0.0 and driver.stopped == 1  # no align commanded


class StuckNeedleLinkLost(StuckNeedle):
    """As StuckNeedle, and its STOP cannot be sent (the link is lost)."""

    def stop(self) -> None:
        super().stop()
        raise DriverLinkError("link to the PLC lost")


def test_a_needle_still_in_is_explained_even_when_the_stop_fails():
    # before, the stop's DriverLinkError replaced the fault: nobody heard that the needle was still in
    driver = StuckNeedleLinkLost(plan([4.0, -3.0, -190.0]).joints, stuck_mm=0.5)
    with pytest.raises(HardwareFault, match=r"counts as inserted; the stop failed: link to the PLC lost") as info:
        retract_needle(driver)
    assert driver.stopped == 1 and isinstance(info.value.__cause__, DriverLinkError)
