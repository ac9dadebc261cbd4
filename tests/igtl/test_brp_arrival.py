"""BRP reports only what it measured (issue 19, case 1 and the lesser flags).

A PLC that stops on its own (the machine's panel, a second ADS client) or raises its
moving flag late must never make MOVE_TO_TARGET say 1 with the tip elsewhere, nor let
the insert go out before the alignment has arrived; the target flags of CURRENT_POSITION
use each joint's own encoder count.
"""

import numpy as np
import pytest

pyigtl = pytest.importorskip("pyigtl")

from brp_harness import Rig, Watched, moving, ready_to_target, status  # noqa: E402
from trusbot.igtl import BRPController, Status  # noqa: E402
from trusbot.igtl.brp import ARRIVAL_COUNTS, STALL_S, arrival_tolerance  # noqa: E402
from trusbot.kinematics.robot import robot_fk  # noqa: E402
from trusbot.params import JOINT_NAMES  # noqa: E402

TARGET = (10.0, -8.0, -200.0)


def _tip(q, rig):
    return robot_fk(q, rig.twin.geometry).needle_tip_mm


def _run_to_step(rig, label, fraction=0.5, limit_s=60.0):
    """Run until the sequence's step ``label`` is ``fraction`` of the way (simulated time)."""
    t_end = rig.twin.time_s + limit_s
    while rig.twin.time_s < t_end:
        step = rig.controller._step
        if step is not None and step.label == label and rig.twin.is_moving():
            start = rig.twin.read_joints()
            span = np.abs(step.target - start).max()
            while rig.twin.is_moving() and np.abs(rig.twin.read_joints() - start).max() < fraction * span:
                rig.run(0.02, 0.02)
            return
        rig.run(0.05, 0.05)
    raise AssertionError(f"step {label} never ran")


def _moving_to_target(seed):
    return moving(seed, TARGET)


def test_a_panel_stop_during_the_align_ends_the_move_with_18_and_the_needle_out():
    """Case 1: the PLC stopped by its own panel mid-align; BRP took bMoving = FALSE as aligned."""
    rig = _moving_to_target(seed=21)
    _run_to_step(rig, "align")
    rig.twin.panel_stop()  # the machine's own panel: not the controller's command
    moves = len(rig.driver.moves)
    result = rig.run_until("MOVE_TO_TARGET")
    assert result.code == Status.HARDWARE_FAILURE, result.status_string
    assert "align did not arrive" in result.status_string and "stopped before its target" in result.status_string
    assert "needle is retracted" in result.status_string
    assert rig.twin.read_joints()[7] == 0.0
    assert len(rig.driver.moves) == moves  # nothing more was commanded: no insert
    assert rig.violations == []


def test_a_stop_from_a_second_client_during_the_insert_is_never_status_1():
    """Case 1: a STOP written by an HMI ended with status 1, the needle 60-95 mm short."""
    rig = _moving_to_target(seed=22)
    _run_to_step(rig, "insert", fraction=0.3)
    rig.twin.stop()  # a second client's STOP: the driver did not send it, BRP sees it stand still
    result = rig.run_until("MOVE_TO_TARGET")
    assert result.code == Status.HARDWARE_FAILURE, result.status_string
    needle = rig.twin.read_joints()[7]
    assert "insert stopped short" in result.status_string and f"{needle:.3f} mm" in result.status_string
    assert 0 < needle < rig.controller.plan.joints[7] - 10
    q = rig.twin.read_joints()
    rig.run(5.0)
    np.testing.assert_array_equal(rig.twin.read_joints(), q)  # no motion after the fault


class LateMovingFlag(Watched):
    """A PLC whose moving flag rises ``LATE_S`` after each move starts (issue: 40 ms)."""

    LATE_S = 0.3

    def __init__(self, twin):
        super().__init__(twin)
        self._started = None

    def move_joints(self, target, *, wait=True):
        duration = super().move_joints(target, wait=wait)
        self._started = self._twin.time_s
        return duration

    def _late(self):
        return self._started is not None and self._twin.time_s - self._started < self.LATE_S

    def is_moving(self):
        return False if self._late() else super().is_moving()

    def wait(self, timeout_s=None):
        if not self._late():  # an old driver: it trusted the flag, so its wait returned at once
            super().wait(timeout_s)


def test_a_late_moving_flag_never_lets_the_insert_go_out_during_the_align():
    rig = Rig(seed=23, driver=LateMovingFlag)
    ready_to_target(rig)
    assert status(rig.target(TARGET), "TARGET").code == Status.OK
    rig.cmd("MOVE_TO_TARGET")
    result = rig.run_until("MOVE_TO_TARGET", dt=0.1)
    assert result.code == Status.OK, result.status_string
    plan = rig.controller.plan
    np.testing.assert_allclose(_tip(rig.twin.read_joints(), rig), plan.target_mm, atol=5e-3)
    tolerance = arrival_tolerance(rig.twin.drive.resolution())
    insert = rig.driver.moves[-1]
    # the insert started where the align ended: the positioner and probe at their targets
    assert np.all(np.abs(insert[0][:6] - plan.joints[:6]) <= tolerance[:6]), insert[0] - plan.joints
    assert rig.violations == []


class ShortMoves(Watched):
    """A PLC that stops every positioner move 0.5 mm-equivalent short and says it is done."""

    def move_joints(self, target, *, wait=True):
        target = np.array(target, float)
        current = self._twin.read_joints()
        target[:6] = current[:6] + 0.98 * (target[:6] - current[:6])
        return super().move_joints(target, wait=wait)


def test_a_plc_that_arrives_elsewhere_is_a_fault_naming_the_joint():
    rig = Rig(seed=24, driver=ShortMoves)
    ready_to_target(rig)
    assert status(rig.target(TARGET), "TARGET").code == Status.OK
    rig.cmd("MOVE_TO_TARGET")
    result = rig.run_until("MOVE_TO_TARGET")
    assert result.code == Status.HARDWARE_FAILURE and "commanded" in result.status_string
    assert any(name in result.status_string for name in JOINT_NAMES[:6])
    assert rig.twin.read_joints()[7] == 0.0


class Frozen(Watched):
    """Encoders that stop updating while the PLC says it moves."""

    def __init__(self, twin):
        super().__init__(twin)
        self.frozen = None

    def read_joints(self):
        return self.frozen.copy() if self.frozen is not None else super().read_joints()


def test_a_move_that_does_not_arrive_in_its_time_bound_is_stopped():
    """The bound is trusbot's own (the move's length at the axes' speeds), not the PLC's word."""
    from trusbot.twin.robot import DriveConfig
    rig = Rig(seed=25)
    ready_to_target(rig)
    assert status(rig.target(TARGET), "TARGET").code == Status.OK
    slow = tuple(v / 10 for v in rig.twin.drive.velocity_limits)
    rig.twin.drive = DriveConfig(velocity_limits=slow)  # drives ten times slower than configured
    rig.cmd("MOVE_TO_TARGET")
    result = rig.run_until("MOVE_TO_TARGET", dt=0.1, limit_s=300)
    assert result.code == Status.HARDWARE_FAILURE, result.status_string
    assert "did not arrive within its time bound" in result.status_string
    assert not rig.twin.is_moving() and rig.twin.read_joints()[7] == 0.0


def test_encoders_frozen_while_the_robot_moves_are_a_fault():
    rig = _moving_to_target(seed=25)
    rig.driver.__class__ = Frozen
    rig.driver.frozen = None
    _run_to_step(rig, "align", fraction=0.2)
    rig.driver.frozen = rig.twin.read_joints()
    result = rig.run_until("MOVE_TO_TARGET", dt=0.1)
    assert result.code == Status.HARDWARE_FAILURE, result.status_string
    assert "unchanged" in result.status_string
    assert not rig.twin.is_moving() and rig.twin.read_joints()[7] == 0.0


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_non_finite_encoder_during_the_move_stops_it(bad):
    rig = _moving_to_target(seed=26)
    rig.driver.__class__ = Frozen
    rig.driver.frozen = None
    _run_to_step(rig, "align", fraction=0.3)
    q = rig.twin.read_joints()
    q[7] = bad
    rig.driver.frozen = q
    result = rig.run_until("MOVE_TO_TARGET")
    assert result.code == Status.HARDWARE_FAILURE and "not a number" in result.status_string
    assert "needle_insertion_mm" in result.status_string and "unknown" in result.status_string
    assert not rig.twin.is_moving()


def test_stall_and_arrival_constants_are_what_the_docs_say():
    assert ARRIVAL_COUNTS < 2 and STALL_S <= 1.0


# ---------------------------------------------------------------------- the target flags
class At:
    """A homed driver whose encoders read ``q``."""

    def __init__(self, twin, q):
        self.twin, self.q = twin, np.asarray(q, float)
        self.resolution = twin.drive.resolution()

    def __getattr__(self, name):
        return getattr(self.twin, name)

    def read_joints(self):
        return self.q.copy()


@pytest.mark.parametrize("counts, expected", [(0.0, "1"), (0.9, "1"), (-1.0, "1"), (2.0, "0"), (-3.0, "0")])
@pytest.mark.parametrize("joint", range(8))
def test_target_flags_use_each_joint_s_own_count(joint, counts, expected):
    """Lesser: HAS_REACHED_TARGET said 0 after a correct arrival (rad and mm mixed in one atol)."""
    rig = Rig(seed=27)
    ready_to_target(rig)
    assert status(rig.target(TARGET), "TARGET").code == Status.OK
    plan = rig.controller.plan.joints
    q = plan.copy()
    q[joint] += counts * rig.twin.drive.resolution()[joint]
    rig.controller.robot = At(rig.twin, q)
    out = rig.string("CURRENT_POSITION")
    flags = {m.device_name: m.string for m in out if m.message_type == "STRING"}
    assert flags["HAS_REACHED_TARGET"] == expected
    assert flags["IS_IN_TARGETING_POS"] == (expected if joint < 6 else "1")


def test_after_real_arrivals_both_flags_say_1():
    """75 of 444 correct arrivals said 0 before: every one of these says 1."""
    rng = np.random.default_rng(3)
    rig = Rig(seed=28)
    ready_to_target(rig)
    for _ in range(12):
        target = [rng.uniform(-20, 20), rng.uniform(-20, 20), rng.uniform(-215, -185)]
        assert status(rig.target(target), "TARGET").code == Status.OK
        rig.cmd("MOVE_TO_TARGET")
        assert rig.run_until("MOVE_TO_TARGET").code == Status.OK
        flags = {m.device_name: m.string for m in rig.string("CURRENT_POSITION") if m.message_type == "STRING"}
        assert flags == {"IS_IN_TARGETING_POS": "1", "HAS_REACHED_TARGET": "1"}, target
        rig.cmd("TARGETING")
    assert rig.violations == []


def test_a_driver_without_a_resolution_needs_the_exact_reading():
    class NoResolution:
        geometry = Rig().twin.geometry

    c = BRPController(NoResolution())
    assert np.all(c.tolerance < 1e-8)


# ---------------------------------------------------------------------- faults stop motion
class FlakyRead(Watched):
    """A driver whose status read fails once while the robot moves (a lost reply)."""

    fail_next = False

    def is_moving(self):
        if self.fail_next:
            self.fail_next = False
            from trusbot.errors import DriverError
            raise DriverError("reading the PLC status: ADS error 1861 (0x745): timeout")
        return super().is_moving()


def test_a_driver_error_while_polling_a_move_stops_the_robot_first():
    """Case 5 (BRP's part): a detected fault left motion running (the poll's error cancelled the
    sequence and sent no STOP)."""
    rig = Rig(seed=29, driver=FlakyRead)
    ready_to_target(rig)
    assert status(rig.target(TARGET), "TARGET").code == Status.OK
    rig.cmd("MOVE_TO_TARGET")
    _run_to_step(rig, "align", fraction=0.3)
    rig.driver.fail_next = True
    out = rig.run(0.1, 0.1)
    told = status(out, "MOVE_TO_TARGET")
    assert told.code == Status.HARDWARE_FAILURE and "1861" in told.status_string
    assert "motion stopped" in told.status_string and not rig.twin.is_moving()
    q = rig.twin.read_joints()
    rig.run(3.0)
    np.testing.assert_array_equal(rig.twin.read_joints(), q)


class RefusesInsert(Watched):
    def move_joints(self, target, *, wait=True):
        if len(self.moves) >= 4:  # homing is not a move; retract, align: the insert is refused
            from trusbot.errors import HardwareFault
            raise HardwareFault("drive of axis 8 faulted")
        return super().move_joints(target, wait=wait)


def test_a_refused_step_ends_the_sequence_with_18_and_the_needle_state():
    rig = Rig(seed=30, driver=RefusesInsert)
    ready_to_target(rig)
    rig.driver.moves.clear()
    rig.driver.moves += [None, None]
    assert status(rig.target(TARGET), "TARGET").code == Status.OK
    rig.cmd("MOVE_TO_TARGET")
    result = rig.run_until("MOVE_TO_TARGET")
    assert result.code == Status.HARDWARE_FAILURE and "insert refused" in result.status_string
    assert "axis 8" in result.status_string and "needle is retracted" in result.status_string


def test_status_1_needs_the_tip_at_the_plan_s_target():
    """The last check: the tip by FK of the encoders within the plan's tolerance (a plan whose
    target and joints disagree by 1 mm is never reported arrived)."""
    import dataclasses
    rig = Rig(seed=31)
    ready_to_target(rig)
    assert status(rig.target(TARGET), "TARGET").code == Status.OK
    p = rig.controller.plan
    rig.controller.plan = dataclasses.replace(p, target_mm=p.target_mm + [1.0, 0.0, 0.0])
    rig.cmd("MOVE_TO_TARGET")
    result = rig.run_until("MOVE_TO_TARGET")
    assert result.code == Status.HARDWARE_FAILURE and "mm from the target (tolerance" in result.status_string
    assert 0.0 < rig.controller.tip_tolerance_mm < 0.1
