"""The twin's TRUS image and the fiducial protocol."""

import numpy as np
import pytest

from trusbot.calibration.registration import register, transform_points
from trusbot.errors import ConfigError
from trusbot.twin import VirtualRobot
from trusbot.twin.imaging import TRUSImage, collect_fiducials, fiducial_targets, rotation_from_rotvec


def test_rotation_from_rotvec_is_a_rotation_about_its_axis():
    R = rotation_from_rotvec([0.0, 0.0, np.pi / 2])
    assert np.allclose(R @ [1.0, 0, 0], [0, 1.0, 0])
    R = rotation_from_rotvec([0.3, -0.2, 0.5])
    assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(R @ np.array([0.3, -0.2, 0.5]), [0.3, -0.2, 0.5])


def test_registration_on_the_twin_finds_the_true_image_frame():
    robot = VirtualRobot(scenario="ideal", rng=3)
    image = TRUSImage.with_error(sigma_mm=0.3, rng=3)
    fid = collect_fiducials(robot, image, robot.truth)
    assert len(fid) == len(fiducial_targets()) and robot.read_joints()[7] == 0.0
    reg = register(fid.image_mm, fid.base_mm, lines=fid.lines)
    assert reg.outliers == ()
    targets = np.array([[0.0, 0.0, -195.0], [12.0, -8.0, -210.0]])
    seen = transform_points(image.true_image_from_base, targets)
    err = np.linalg.norm(reg.to_base(seen) - targets, axis=-1)
    assert np.all(err < 4.0 * reg.predicted_tre_mm(targets))
    # the true error is there to be found
    nominal = TRUSImage.with_error(rotation_rad=(0, 0, 0), translation_mm=(0, 0, 0)).true_base_from_image
    assert np.linalg.norm(nominal[:3, 3] - reg.base_from_image[:3, 3]) > 1.0


def test_image_refuses_a_non_rigid_frame():
    with pytest.raises(ConfigError, match="rigid"):
        TRUSImage(np.diag([2.0, 1, 1, 1]))
    with pytest.raises(ConfigError, match="sigma"):
        TRUSImage(np.eye(4), sigma_mm=-1.0)


def test_turn_probe_retracts_the_needle_before_the_probe_moves():
    from trusbot.twin import VirtualRobot
    from trusbot.twin.imaging import turn_probe
    robot = VirtualRobot(rng=3)
    robot.home()
    q = robot.read_joints()
    q[7] = 30.0
    robot.move_joints(q)  # the needle in: a direct probe move would be refused (DESIGN §9)
    moves = []
    original = robot.move_joints
    robot.move_joints = lambda target, **kw: (moves.append(np.array(target)), original(target, **kw))[1]
    read = turn_probe(robot, 0.2, 35.0)
    assert moves[0][7] == 0.0 and np.allclose(moves[0][:2], q[:2])  # first only the needle, out
    assert np.allclose(read[[0, 1, 7]], [0.2, 35.0, 0.0], atol=1e-3)
