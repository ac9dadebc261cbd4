"""Running the probe and needle protocols on the twin (twin/experiments.py)."""

import numpy as np
import pytest

from trusbot.protocols import DEFAULT_MARKER_MM, needle_protocol, probe_protocol
from trusbot.twin import (MARKER_MOUNTING_SD_MM, VirtualRobot, run_needle_protocol, run_probe_protocol,
                          simulation_twin, true_marker_mm)
from trusbot.trackers.optical import OpticalTracker


def test_the_marker_is_mounted_a_few_mm_off_its_nominal_place_per_seed():
    a, b = true_marker_mm(0), true_marker_mm(1)
    assert not np.allclose(a, b)
    for m in (a, b):
        assert np.all(np.abs(m - DEFAULT_MARKER_MM) < 4 * MARKER_MOUNTING_SD_MM)
    np.testing.assert_array_equal(true_marker_mm(0), true_marker_mm(0))
    np.testing.assert_array_equal(true_marker_mm(np.random.default_rng(7)),
                                  true_marker_mm(int(np.random.default_rng(7).integers(2**63))))


def test_probe_protocol_on_an_unhomed_twin_with_the_needle_in():
    """The runner homes the twin (needle first) and reads the marker where it really is."""
    robot = VirtualRobot(tracker=OpticalTracker(sigma_mm=0.0), rng=3)
    protocol = probe_protocol(rotations=3, translations=2, repetitions=1)
    calls = []
    data = run_probe_protocol(robot, protocol, marker_mm=(20.0, 5.0, 35.0),
                              progress=lambda done, total: calls.append((done, total)))
    assert robot.homed and calls == [(k + 1, 6) for k in range(6)]
    np.testing.assert_allclose(data.joints, protocol.joints, atol=1e-3)  # encoder counts
    q = robot.read_joints()
    assert q[7] == 0.0
    # the last reading is the true marker point at the last pose (a noise-free tracker)
    np.testing.assert_allclose(data.marker_mm[-1], robot.true_probe_point(np.array([20.0, 5.0, 35.0])))
    assert data.extra["repetition"] == ["0"] * 6


def test_needle_protocol_retracts_before_each_positioner_move_and_at_the_end():
    robot = simulation_twin("needle", rng=4, scenario="ideal")
    protocol = needle_protocol(poses=3, depths=3, rotations=2)
    moves = []
    original = robot.move_joints

    def spy(target, **kw):
        moves.append((robot.read_joints(), np.asarray(target, float).copy()))
        return original(target, **kw)
    robot.move_joints = spy
    data = run_needle_protocol(robot, protocol)
    assert len(data) == 18
    for before, target in moves:
        if not np.allclose(before[2:6], target[2:6]):  # a positioner move: the needle out, and stays out
            assert before[7] == 0.0 and target[7] == 0.0
    assert robot.read_joints()[7] == 0.0
    np.testing.assert_allclose(data.needle[:, 1], np.tile(np.repeat([0.0, 50.0, 100.0], 2), 3), atol=1e-3)
    assert data.extra["pose"][:6] == ["0"] * 6 and data.extra["depth"][:2] == ["0", "0"]
    # the tip was read with the needle in: the last reading is 100 mm beyond T2 (± the errors)
    t2 = robot.true_end_points()[1]
    assert 95.0 < np.linalg.norm(data.tip_mm[-1] - t2) < 105.0


def test_needle_protocol_refuses_a_pose_the_positioner_cannot_take():
    from trusbot import UnreachableError
    robot = simulation_twin("needle", rng=0, scenario="ideal")
    with pytest.raises(UnreachableError):
        run_needle_protocol(robot, needle_protocol(entry_radius_mm=40.0, tilt_rad=0.35))
