"""Insertion frames from the twin's simulated motion, and the GIF written from them."""

import json

import numpy as np
import pytest
from matplotlib import animation
from PIL import Image

from trusbot.errors import TrusbotError
from trusbot.params import Calibration, RobotGeometry
from trusbot.planning import plan
from trusbot.twin import VirtualRobot
from trusbot.viz.animation import frame_indices, write_animation
from trusbot.viz.motion import Motion, motion_from_log, record_insertion

GEOMETRY = RobotGeometry()


@pytest.fixture(scope="module")
def planned():
    return plan([5.0, -3.0, -200.0], entry=[2.0, 3.0, -140.0])


def _robot():
    robot = VirtualRobot(GEOMETRY, truth=Calibration(), scenario="ideal", rng=3)
    robot.home()
    return robot


@pytest.fixture(scope="module")
def motion(planned):
    return record_insertion(_robot(), planned.joints, max_frames=30)


def test_frames_follow_the_safe_sequence(motion, planned):
    assert 7 <= len(motion) <= 30
    steps = [s for k, s in enumerate(motion.step) if k == 0 or s != motion.step[k - 1]]
    assert steps == ["start", "align", "insert"]  # home has the needle out: nothing to retract
    align = np.array([s == "align" for s in motion.step])
    insert = np.array([s == "insert" for s in motion.step])
    assert np.all(motion.joints[align, 7] == 0.0), "the needle moved during the alignment"
    held = motion.joints[insert][:, :6]
    np.testing.assert_array_equal(held, np.broadcast_to(held[0], held.shape))
    assert np.all(np.diff(motion.time_s) > 0)
    res = VirtualRobot().drive.resolution()
    assert np.all(np.abs(motion.joints[-1] - planned.joints) <= res)
    # the needle advances monotonically while inserting
    assert np.all(np.diff(motion.joints[insert, 7]) > 0)


def test_frames_are_bounded(planned):
    m = record_insertion(_robot(), planned.joints, max_frames=10, frames_per_second=100.0)
    assert len(m) <= 10
    with pytest.raises(TrusbotError, match="at least 7"):
        record_insertion(_robot(), planned.joints, max_frames=5)


def test_a_retract_comes_first_when_the_needle_is_in(planned):
    robot = _robot()
    q = robot.read_joints()
    q[7] = 20.0
    robot.move_joints(q)
    m = record_insertion(robot, planned.joints, max_frames=40)
    assert m.step[1] == "retract"
    assert m.joints[[s == "retract" for s in m.step]][-1, 7] == 0.0


def test_frame_indices():
    assert frame_indices(5, 10).tolist() == [0, 1, 2, 3, 4]
    idx = frame_indices(100, 12)
    assert len(idx) <= 12 and idx[0] == 0 and idx[-1] == 99


def test_gif_has_the_frames(tmp_path, motion, planned):
    out = tmp_path / "insertion.gif"
    n = write_animation(motion, out, GEOMETRY, target_mm=planned.target_mm, fps=10, max_frames=12,
                        hold_frames=3, dpi=50)
    drawn = len(frame_indices(len(motion), 12)) + 3
    with Image.open(out) as im:
        # Pillow merges the identical hold frames into the last one, lengthening it; the count
        # returned (and printed by `trusbot view`) is the file's (it said 3 more)
        assert im.n_frames == n == drawn - 3
        durations = []
        for k in range(im.n_frames):
            im.seek(k)
            durations.append(im.info["duration"])
        assert im.size == (500, 280)
    assert sum(durations) == pytest.approx(drawn * 100, abs=drawn)
    assert out.stat().st_size < 2_000_000
    assert [p.name for p in tmp_path.iterdir()] == ["insertion.gif"]


def test_bad_outputs(tmp_path, motion):
    with pytest.raises(TrusbotError, match="'.avi'"):
        write_animation(motion, tmp_path / "a.avi")
    with pytest.raises(TrusbotError, match="no samples"):
        write_animation(Motion(np.zeros(0), np.zeros((0, 8)), ()), tmp_path / "a.gif")
    if not animation.writers.is_available("ffmpeg"):
        with pytest.raises(TrusbotError, match="ffmpeg"):
            write_animation(motion, tmp_path / "a.mp4")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(not animation.writers.is_available("ffmpeg"), reason="ffmpeg is not installed")
def test_mp4(tmp_path, motion):
    out = tmp_path / "a.mp4"
    write_animation(motion, out, max_frames=6, dpi=40)
    assert out.stat().st_size > 0


def test_joint_log_round_trip(motion):
    doc = json.loads(json.dumps(motion.to_dict()))
    back = motion_from_log(doc)
    np.testing.assert_array_equal(back.joints, motion.joints)
    assert back.step == motion.step
    bad = dict(doc, joints=[row[:7] for row in doc["joints"]])
    with pytest.raises(TrusbotError, match="rows of 8"):
        motion_from_log(bad)
    with pytest.raises(TrusbotError, match="schema"):
        motion_from_log({"joints": []})
