"""``sim --images``: the twin's TRUS frames over OpenIGTLink, read back as a client would."""

import socket

import numpy as np
import pytest

pytest.importorskip("pyigtl")

from trusbot.igtl.messages import read_message
from trusbot.imaging import SAGITTAL, TRANSVERSE, detect_needle, probe_from_image
from trusbot.planning import plan
from trusbot.sim.image_stream import DEVICES, ImageStream
from trusbot.twin import VirtualRobot
from trusbot.twin.imaging import move_to_plan


def test_stream_sends_both_planes_with_the_image_to_probe_transform_and_the_needle_in_it():
    robot = VirtualRobot()
    robot.home()
    move_to_plan(robot, plan([0.0, 0.0, -190.0], current=robot.read_joints()).joints)
    with ImageStream(robot, port=0, rate_hz=20.0) as stream, \
            socket.create_connection(("127.0.0.1", stream.port), timeout=10.0) as sock:
        got = {}
        while len(got) < 2:
            m = read_message(sock, max_body=2**21)
            got[m.device_name] = m
    assert set(got) == set(DEVICES.values())
    sag = got[DEVICES["sagittal"]]
    frame = np.asarray(sag.image)[0]
    assert frame.shape == SAGITTAL.shape and frame.dtype == np.uint8
    expected = probe_from_image(SAGITTAL) @ np.diag([SAGITTAL.pixel_mm, SAGITTAL.pixel_mm, 1.0, 1.0])
    assert np.allclose(sag.ijk_to_world_matrix, expected, atol=1e-6)
    trans = got[DEVICES["transverse"]]
    assert np.allclose(trans.ijk_to_world_matrix[:3, 3], probe_from_image(TRANSVERSE)[:3, 3], atol=1e-6)
    # the needle is in the sagittal frame: the detector finds it advancing to the right
    d = detect_needle(frame, SAGITTAL.pixel_mm)
    assert d.found and d.direction[0] > 0.9


def test_bad_rate_is_refused():
    from trusbot.errors import ConfigError
    with pytest.raises(ConfigError, match="rate"):
        ImageStream(VirtualRobot(), rate_hz=0.0)


def test_trusbot_sim_images_prints_a_third_url_that_streams_frames():
    import signal
    import subprocess
    import sys
    pytest.importorskip("pyads")
    p = subprocess.Popen([sys.executable, "-m", "trusbot", "sim", "--ads-port", "0", "--igtl-port", "0",
                          "--images", "--image-port", "0", "--image-rate-hz", "5", "--scenario", "ideal"],
                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        lines = [p.stdout.readline().strip() for _ in range(3)]
        assert lines[0].startswith("ads://") and lines[1].startswith("igtl://") and lines[2].startswith("igtl://")
        host, port = lines[2][len("igtl://"):].rsplit(":", 1)
        with socket.create_connection((host, int(port)), timeout=30.0) as sock:
            m = read_message(sock, max_body=2**21)
        assert m.device_name in DEVICES.values() and np.asarray(m.image).shape[1:] == (512, 512)
    finally:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
