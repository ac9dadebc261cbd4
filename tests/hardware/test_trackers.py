"""Tracker sources: the twin in process and the OpenIGTLink stream ``trusbot sim`` serves."""

import json
import time

import numpy as np
import pytest

pytest.importorskip("pyigtl")

from trusbot.errors import ConfigError, DataFileError, TrackerError
from trusbot.sim.tracker_stream import TrackerStream
from trusbot.cli._robots import open_tracker
from trusbot.params import STAGE_JOINTS
from trusbot.trackers.igtl import IgtlTracker, SenderClock, parse_igtl_url
from trusbot.trackers.registration import read_registration
from trusbot.trackers.twin import TwinTracker, true_tool_points
from trusbot.twin.robot import VirtualRobot
from trusbot.trackers.optical import OpticalTracker


def _rigid(seed=0):
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = q, rng.uniform(-500, 500, 3)
    return T


@pytest.fixture
def robot():
    r = VirtualRobot(rng=8, tracker=OpticalTracker(tracker_from_base=_rigid(1),
                                                    rng=np.random.default_rng(2)))
    r.home()
    return r


def test_stream_readings_through_the_registration_are_the_true_points(robot):
    with TrackerStream(robot, rate_hz=200) as stream, \
            IgtlTracker(stream.url, base_from_tracker=np.linalg.inv(robot.tracker.tracker_from_base)) as t:
        truth = true_tool_points(robot)
        for tool in ("top", "bottom", "ins", "tip"):
            x = t.sample(tool, 20)
            assert x.shape == (20, 3)
            # 20 readings of σ = 0.015 mm: the mean lies within 5σ/√20 of the truth
            assert np.all(np.abs(x.mean(axis=0) - truth[tool]) < 5 * 0.015 / np.sqrt(20))
            assert 0.005 < x.std(axis=0).mean() < 0.03


def test_samples_are_fresh_not_old_messages(robot):
    with TrackerStream(robot, rate_hz=50) as stream, IgtlTracker(stream.url) as t:
        t.sample("top", 1)
        time.sleep(0.2)  # real time: 10 messages arrive meanwhile; none of them may be returned
        start = time.monotonic()
        t.sample("top", 3)
        assert time.monotonic() - start > 2 / 50 * 0.9


def test_a_frame_taken_before_the_call_but_read_after_it_is_not_fresh(robot):
    """Frames reach the client 0.3 s after they were taken (a tracker's pipeline, or our reader
    behind under load): the samples asked for right after a move are of the new pose. Before: every
    reading *read* after the call was fresh, and all three were of the pose before the move."""
    import threading
    lock = threading.Lock()
    base = np.linalg.inv(robot.tracker.tracker_from_base)
    with TrackerStream(robot, lock=lock, rate_hz=100, latency_s=0.3) as stream, \
            IgtlTracker(stream.url, base_from_tracker=base) as t:
        t.sample("top", 1, timeout_s=3)  # the stream runs
        before = true_tool_points(robot)["top"]
        q = robot.read_joints()
        q[list(STAGE_JOINTS["top"])] += 0.2  # both discs: the stage end turns about its centre
        with lock:
            robot.move_joints(q)
        after = true_tool_points(robot)["top"]
        assert np.linalg.norm(after - before) > 1.0  # mm
        x = t.sample("top", 3, timeout_s=3)
        assert np.all(np.linalg.norm(x - after, axis=1) < 0.1), (x, after, before)


def test_the_sender_clock_removes_the_varying_delay_of_an_unsynchronised_clock():
    """The sender's clock 1000 s ahead, delays of 1-50 ms: a message our reader was 0.2 s late to
    counts from when it was taken (+ the smallest delay), not from when it was read."""
    clock = SenderClock(synchronised=False, window_s=10.0)
    rng = np.random.default_rng(0)
    for k in range(100):
        taken = 0.01 * k
        clock.acquired(taken + 1000.0, taken + rng.uniform(0.001, 0.05))
    clock.acquired(1001.0 + 0.0005, 1.0005 + 0.001)  # the smallest delay: 1 ms
    assert clock.acquired(1001.5, 1.5 + 0.2) == pytest.approx(1.5 + 0.001, abs=1e-9)
    assert clock.acquired(0.0, 2.0) == 2.0  # no timestamp: its arrival
    later = clock.acquired(1013.0, 13.0 + 0.02)  # the 1-ms message left the 10-s window
    assert later == pytest.approx(13.0 + 0.02, abs=1e-9)
    synced = SenderClock(synchronised=True)
    assert synced.acquired(1001.5, 1.7, wall_minus_monotonic_s=1000.0) == pytest.approx(1.5)
    assert synced.acquired(1002.0, 1.7, wall_minus_monotonic_s=1000.0) == 1.7  # never after arrival


@pytest.mark.parametrize("invalid, why", [(False, "no new message"), (True, "flagged invalid")])
def test_a_tool_out_of_view_is_never_read(robot, invalid, why):
    with TrackerStream(robot, rate_hz=100) as stream, IgtlTracker(stream.url) as t:
        t.sample("tip", 2)
        stream.hide("tip", flag_invalid=invalid)
        time.sleep(0.05)  # real time: messages sent before the hide have no observable end to wait on
        with pytest.raises(TrackerError, match=rf"'tip'.*out of view: 0 of 3 readings.*{why}"):
            t.sample("tip", 3, timeout_s=0.3)
        assert t.sample("top", 2).shape == (2, 3)  # the other tools are still seen
        stream.show("tip")
        assert t.sample("tip", 3).shape == (3, 3)


def test_a_lost_stream_is_an_error(robot):
    stream = TrackerStream(robot).start()
    t = IgtlTracker(stream.url)
    t.sample("top", 1)
    stream.close()
    with pytest.raises(TrackerError, match="lost|out of view"):
        t.sample("top", 1, timeout_s=0.5)
    t.close()


def test_device_names_are_configurable(robot):
    with TrackerStream(robot, devices={"top": "StylusToTracker"}) as stream, \
            IgtlTracker(stream.url, devices={"top": "StylusToTracker"}) as t:
        assert t.sample("top", 2).shape == (2, 3)
        with pytest.raises(ConfigError, match="no device name for tool 'ins'"):
            t.sample("ins", 1)


def test_no_stream_at_the_address():
    with pytest.raises(TrackerError, match="cannot connect"):
        IgtlTracker("igtl://127.0.0.1:1", connect_timeout_s=0.5)


@pytest.mark.parametrize("url", ["igtl://host", "tcp://h:1", "igtl://h:0", "igtl://h:x"])
def test_bad_igtl_urls(url):
    with pytest.raises(ConfigError, match="not igtl://HOST:PORT"):
        parse_igtl_url(url)


def test_registration_files(tmp_path):
    T = _rigid(3)
    text = tmp_path / "reg.txt"
    text.write_text("# base_from_tracker, mm\n" + "\n".join(" ".join(repr(float(v)) for v in row) for row in T))
    np.testing.assert_array_equal(read_registration(text), T)
    js = tmp_path / "reg.json"
    js.write_text(json.dumps({"base_from_tracker": T.tolist()}))
    np.testing.assert_array_equal(read_registration(js), T)


@pytest.mark.parametrize("content, match", [
    ("1 0 0\n0 1 0\n0 0 1", "must be 4x4"),
    ("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1", "not rigid"),
    ("1 0 0 0\n0 1 0 0\n0 0 1 0\n1 0 0 1", "last row"),
    ("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 x", "4x4 matrix of numbers"),
    ("-1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1", "not rigid"),
])
def test_bad_registrations_are_refused(tmp_path, content, match):
    p = tmp_path / "reg.txt"
    p.write_text(content)
    with pytest.raises(DataFileError, match=match):
        read_registration(p)


def test_twin_tracker_in_process(robot):
    t = TwinTracker(robot)
    x = t.sample("ins", 50)
    assert np.all(np.abs(x.mean(axis=0) - true_tool_points(robot)["ins"]) < 0.02)
    t.hidden.add("ins")
    with pytest.raises(TrackerError, match="out of the tracker's view"):
        t.sample("ins", 1)


def test_twin_tracker_needs_the_in_process_twin():
    with pytest.raises(ConfigError, match="in-process twin only"):
        open_tracker("twin", robot=object())


@pytest.mark.parametrize("bad", ["scaled", "mirrored", "nan", "shape"])
def test_a_registration_given_in_code_is_checked_as_the_file_is(bad):
    # base_from_tracker maps every reading: a non-rigid or non-finite one is refused before use
    import socket

    T = np.eye(4)
    if bad == "scaled":
        T[:3, :3] *= 1.01
    elif bad == "mirrored":
        T[0, 0] = -1.0
    elif bad == "nan":
        T[1, 3] = np.nan
    else:
        T = np.eye(3)
    with socket.create_server(("127.0.0.1", 0)) as server:
        url = f"igtl://127.0.0.1:{server.getsockname()[1]}"
        with pytest.raises(ConfigError, match="base_from_tracker"):
            IgtlTracker(url, base_from_tracker=T).close()
