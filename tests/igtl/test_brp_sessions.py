"""One navigator at a time, fresh sessions, slow and non-ASCII input, over real sockets on loopback."""

import contextlib
import io
import logging
import re
import socket
import struct
import time
from pathlib import Path

import numpy as np
import pytest

pyigtl = pytest.importorskip("pyigtl")

from test_brp_server import Nav, _raw_header, calibrated, send_target  # noqa: E402
from trusbot.igtl import BRPController, BRPServer, Phase, Status  # noqa: E402
from trusbot.igtl.messages import HEADER_SIZE, pack  # noqa: E402
from trusbot.twin import VirtualRobot, WallClock  # noqa: E402
from waiting import wait_until  # noqa: E402


def server_for(speed=400.0, seed=5, **kw):
    robot = VirtualRobot(scenario="ideal", rng=seed, clock=WallClock(speed=speed))
    controller = BRPController(robot)
    return BRPServer(controller, port=0, tick_s=0.005, **kw).start()


_BUFFERS: dict = {}


def read_one(sock, timeout=3.0):
    """One whole message from a raw socket (bytes beyond it are kept); None at end of file."""
    sock.settimeout(timeout)
    data = _BUFFERS.pop(sock.fileno(), b"")

    def fill(n):
        nonlocal data
        while len(data) < n:
            chunk = sock.recv(4096)
            if not chunk:
                return False
            data += chunk
        return True

    if not fill(HEADER_SIZE):
        return None
    size = struct.unpack("> Q", data[42:50])[0]
    if not fill(HEADER_SIZE + size):
        return None
    header = pyigtl.MessageBase.parse_header(data[:HEADER_SIZE])
    m = pyigtl.MessageBase.create_message(header["message_type"])
    m.unpack(header, data[HEADER_SIZE:HEADER_SIZE + size])
    _BUFFERS[sock.fileno()] = data[HEADER_SIZE + size:]
    return m


def test_a_second_connection_is_refused_while_a_navigator_is_connected(caplog):
    server = server_for()
    nav = Nav(server.port)
    try:
        assert nav.cmd("START_UP").code == Status.OK
        with caplog.at_level(logging.WARNING, logger="trusbot.igtl"):
            intruder = socket.create_connection(("127.0.0.1", server.port), timeout=3)
            refusal = read_one(intruder)
            assert refusal.device_name == "CONNECTION" and refusal.code == Status.ACCESS_DENIED
            assert read_one(intruder) is None  # and closed
            intruder.close()
        assert "refused a connection" in caplog.text and "--allow-takeover" in caplog.text
        assert nav.cmd("PLANNING").code == Status.OK  # the navigator's session goes on
        assert server.controller.phase is Phase.PLANNING
    finally:
        nav.close()
        server.stop()


def test_with_allow_takeover_the_newcomer_replaces_and_motion_stops_as_on_a_lost_link():
    server = server_for()
    robot, controller = server.controller.robot, server.controller
    nav = Nav(server.port)
    newcomer = None
    try:
        calibrated(nav)
        assert send_target(nav, [15.0, -12.0, -210.0]).code == Status.OK
        planned = controller.plan.joints
        robot.clock.speed = 1.0  # 6.5 s of motion: the takeover stops it long before
        nav.send(pyigtl.StringMessage("MOVE_TO_TARGET", device_name="CMD_99"))
        assert wait_until(robot.is_moving)
        server.allow_takeover = True
        newcomer = Nav(server.port)
        assert wait_until(lambda: controller.phase is Phase.UNDEFINED)
        q = robot.read_joints()
        assert not robot.is_moving()
        time.sleep(0.1)  # real time: the robot must stay where it stopped while the clock runs
        np.testing.assert_array_equal(robot.read_joints(), q)
        assert not np.allclose(q, planned)
        assert controller.image_from_base is None and controller.plan is None
        newcomer.query("CURRENT_STATUS")
        assert newcomer.wait("UNDEFINED").code == Status.OK
    finally:
        nav.close()
        if newcomer is not None:
            newcomer.close()
        server.stop()


def _readme_client():
    readme = (Path(__file__).parents[2] / "docs" / "slicer.md").read_text()
    section = readme[readme.index("A Python client"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_the_readme_client_run_twice_gets_the_same_replies():
    """The issue: the second run got 5 for START_UP/PLANNING/CALIBRATION and used the old registration."""
    code = _readme_client()
    assert "18944" in code and ".stop()" in code
    server = server_for(speed=200.0)
    runs = []
    try:
        for _ in range(2):
            out = io.StringIO()
            with contextlib.redirect_stdout(out):
                exec(code.replace("18944", str(server.port)), {})
            runs.append(out.getvalue())
            assert wait_until(lambda: not server.connected)
    finally:
        server.stop()
    assert runs[0] == runs[1]
    assert runs[0].split()[:6] == ["START_UP", "1", "PLANNING", "1", "CALIBRATION", "1"]
    assert runs[0].rstrip().endswith("1")  # MOVE_TO_TARGET OK


def _string_bytes(device, raw_text, encoding=106):
    body = struct.pack("> H H", encoding, len(raw_text)) + raw_text
    return _raw_header("STRING", device, body) + body


def test_a_non_ascii_string_command_gets_a_reply_and_no_traceback(caplog):
    server = server_for()
    try:
        with caplog.at_level(logging.INFO, logger="trusbot.igtl"):
            s = socket.create_connection(("127.0.0.1", server.port), timeout=3)
            s.sendall(_string_bytes("CMD_1", "STÄRT_UP".encode()))
            ack, current, reply = read_one(s), read_one(s), read_one(s)
            assert ack.device_name == "ACK_1" and ack.string == "ST\\xc4RT_UP"
            assert current.device_name == "CURRENT_STATUS"
            assert reply.device_name == "CMD_1" and reply.code == Status.UNKNOWN_INSTRUCTION
            s.sendall(_string_bytes("CMD_2", b"\xff\xfe", encoding=3))      # not even ASCII
            s.sendall(pack(pyigtl.StringMessage("", device_name="CURRENT_STATUS")))
            assert read_one(s).device_name == "UNDEFINED"                     # the link still works
            s.close()
        assert not [r for r in caplog.records if r.exc_info], "a traceback was logged"
    finally:
        server.stop()


def test_a_message_trickling_in_slower_than_the_minimum_rate_closes_its_link(caplog):
    # a 1-s grace: ten times the pause below (a sleep stretches on a loaded machine), and the
    # trickle of the whole message at 20 bytes/s takes several seconds
    server = server_for(message_grace_s=1.0)
    try:
        data = pack(pyigtl.StringMessage("", device_name="CURRENT_STATUS"))
        s = socket.create_connection(("127.0.0.1", server.port), timeout=3)
        s.sendall(data[:20])                               # a fast first half, then a pause within the grace
        time.sleep(0.1)  # real time: the pause under test
        s.sendall(data[20:])
        assert read_one(s).device_name == "UNDEFINED"
        with caplog.at_level(logging.WARNING, logger="trusbot.igtl"):
            closed = False
            for byte in data:                              # 20 bytes/s: far below the minimum rate
                try:
                    s.sendall(bytes([byte]))
                except OSError:
                    closed = True
                    break
                time.sleep(0.05)  # real time: the sending rate under test
            assert closed or read_one(s) is None
        assert "too slow" in caplog.text
        s.close()
        assert wait_until(lambda: not server.connected)
    finally:
        server.stop()


def test_the_body_deadline_grows_with_the_body_size():
    """A 1 MiB body may take 2 s + 1 MiB / 10 kB/s; the limits are the documented constants."""
    from trusbot.igtl import messages
    assert messages.MESSAGE_GRACE_S == 2.0 and messages.MIN_BYTES_PER_S == 10_000.0
    # the deadline here: 0.3 s + 1.2 kB / 500 B/s = 2.7 s, over five times the 0.48 s the sending
    # takes (sleeps stretch on a loaded machine: the margin keeps the verdict off the machine's load;
    # at 1 kB/s it was 1.5 s); the sending outlasts the 0.3-s grace alone, however loaded the machine
    server = server_for(message_grace_s=0.3, min_bytes_per_s=500.0)
    try:
        text = b"x" * 1200                                  # 0.48 s at 2.5 kB/s: beyond the 0.3-s grace alone
        body = struct.pack("> H H", 3, len(text)) + text
        s = socket.create_connection(("127.0.0.1", server.port), timeout=3)
        s.sendall(_raw_header("STRING", "CURRENT_STATUS", body))
        for i in range(0, len(body), 100):
            s.sendall(body[i:i + 100])
            time.sleep(0.04)                                # real time: 2.5 kB/s is the rate under test
        assert read_one(s).device_name == "UNDEFINED"
        s.close()
    finally:
        server.stop()


def test_a_failing_motion_tick_stops_the_robot(caplog):
    """A bug in the controller's tick leaves nobody watching the motion: the server stops it."""
    server = server_for()
    robot = server.controller.robot
    try:
        robot.home()                               # at 400x
        robot.clock.speed = 1.0
        q = robot.read_joints()
        q[2:4] += 3.0
        robot.move_joints(q, wait=False)           # wall clock at speed 1: 3.75 s of motion (homing
        assert robot.is_moving()                   # at speed 1 took 1 s: a loaded machine could end it)

        def broken(dt):
            raise RuntimeError("bug")
        with caplog.at_level(logging.ERROR, logger="trusbot.igtl"):
            server.controller.tick = broken
            assert wait_until(lambda: not robot.is_moving(), timeout_s=2.0)
        assert "stopping the robot" in caplog.text
    finally:
        server.stop()


def test_serve_wires_allow_takeover_and_the_real_time_twin(monkeypatch):
    import trusbot.igtl
    from trusbot.cli import main
    seen = {}

    class FakeServer:
        port = 1

        def __init__(self, controller, host, port, **kwargs):
            seen.update(kwargs, controller=controller)

        def start(self):
            return self

        def request_stop(self):
            pass

        def serve_forever(self):
            pass

    monkeypatch.setattr(trusbot.igtl, "BRPServer", FakeServer)
    import signal
    monkeypatch.setattr(signal, "signal", lambda *a: None)  # leave the test process's handlers alone
    assert main(["serve", "--allow-takeover", "--speed", "7"]) == 0
    assert seen["allow_takeover"] is True
    clock = seen["controller"].robot.clock
    assert not clock.manual and clock.speed == 7.0
    assert main(["serve", "--speed", "7"]) == 0 and seen["allow_takeover"] is False
    assert main(["serve", "--speed", "nan"]) == 2
