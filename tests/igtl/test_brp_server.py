"""The ten BRP scenarios, replayed by a real OpenIGTLink client (pyigtl) on loopback."""

import json
import socket
import struct
import time

import numpy as np
import pytest

pyigtl = pytest.importorskip("pyigtl")

from trusbot.cli import main  # noqa: E402
from trusbot.igtl import TRANSITIONS, BRPController, BRPServer, Phase, Status  # noqa: E402
from trusbot.igtl.messages import CRC64, pack, status_message  # noqa: E402
from trusbot.twin import VirtualRobot, WallClock  # noqa: E402
from waiting import wait_until  # noqa: E402

IMAGE_FROM_BASE = np.array([[0.0, -1.0, 0.0, 12.0], [1.0, 0.0, 0.0, -30.0],
                            [0.0, 0.0, 1.0, 250.0], [0.0, 0.0, 0.0, 1.0]])


def to_image(p):
    return (IMAGE_FROM_BASE @ np.append(p, 1.0))[:3]


class Nav:
    """A navigation client: pyigtl underneath, BRP conventions on top."""

    def __init__(self, port):
        self.client = pyigtl.OpenIGTLinkClient("127.0.0.1", port)
        self.n = 0
        deadline = time.time() + 5
        while not self.client.is_connected() and time.time() < deadline:
            time.sleep(0.01)

    def send(self, message):
        assert self.client.send_message(message, wait=True)

    def wait(self, name, timeout=5.0):
        m = self.client.wait_for_message(name, timeout)
        assert m is not None, f"no {name} within {timeout} s"
        return m

    def drain(self):
        self.client.get_latest_messages()

    def cmd(self, phase, timeout=5.0):
        self.n += 1
        self.drain()
        self.send(pyigtl.StringMessage(phase, device_name=f"CMD_{self.n}"))
        assert self.wait(f"ACK_{self.n}").string == phase
        return self.wait(phase, timeout)

    def transform(self, name, matrix):
        self.n += 1
        self.drain()
        self.send(pyigtl.TransformMessage(matrix, device_name=f"{name}_{self.n}"))
        echo = self.wait(f"ACK_{self.n}")
        return echo

    def query(self, name):
        self.drain()
        self.send(pyigtl.StringMessage("", device_name=name))

    def close(self):
        self.client.stop()


@pytest.fixture
def rig():
    robot = VirtualRobot(scenario="ideal", rng=5, clock=WallClock(speed=400.0))
    controller = BRPController(robot)
    server = BRPServer(controller, port=0, tick_s=0.005).start()
    nav = Nav(server.port)
    yield nav, controller, robot, server
    nav.close()
    server.stop()


def calibrated(nav):
    assert nav.cmd("START_UP").code == Status.OK
    assert nav.cmd("PLANNING").code == Status.OK
    assert nav.cmd("CALIBRATION").code == Status.OK
    echo = nav.transform("CLB", IMAGE_FROM_BASE)
    np.testing.assert_allclose(echo.matrix, IMAGE_FROM_BASE, atol=1e-5)
    assert nav.wait("CALIBRATION").code == Status.OK
    assert nav.cmd("TARGETING").code == Status.OK


def send_target(nav, base_point):
    T = np.eye(4)
    T[:3, 3] = to_image(base_point)
    nav.transform("TGT", T)
    return nav.wait("TARGET")


def test_scenario_normal_operation(rig):
    nav, controller, robot, _ = rig
    calibrated(nav)
    target = np.array([6.0, 4.0, -195.0])
    assert send_target(nav, target).code == Status.OK
    reach = nav.wait("REACHABLE_TARGET").matrix
    np.testing.assert_allclose(reach[:3, 3], to_image(target), atol=1e-3)
    assert nav.cmd("MOVE_TO_TARGET", timeout=20).code == Status.OK
    nav.query("CURRENT_POSITION")
    pos = nav.wait("CURRENT_POSITION").matrix
    np.testing.assert_allclose(pos[:3, 3], to_image(target), atol=1e-2)
    assert nav.wait("IS_IN_TARGETING_POS").string == "1"
    assert nav.wait("HAS_REACHED_TARGET").string == "1"
    nav.query("CURRENT_STATUS")
    assert nav.wait("MOVE_TO_TARGET").code == Status.OK
    nav.query("RETRACT_NEEDLE")
    assert nav.wait("ACK_RETRACT_NEEDLE").code == Status.OK
    assert nav.wait("RETRACT_NEEDLE").code == Status.OK
    assert robot.read_joints()[7] == 0.0


def test_cmd_ack_and_current_status_follow_the_protocol(rig):
    nav, *_ = rig
    nav.n += 1
    nav.send(pyigtl.StringMessage("START_UP", device_name=f"CMD_{nav.n}"))
    assert nav.wait(f"ACK_{nav.n}").string == "START_UP"
    cur = nav.wait("CURRENT_STATUS")
    assert cur.code == Status.OK and cur.error_name == "START_UP"
    assert nav.wait("START_UP").code == Status.OK


def test_scenario_start_up_error(rig):
    """START_UP resets faults (the operator's reset) and homes: a fault that stays is 18."""
    nav, _, robot, _ = rig
    robot.inject_fault("disc 3 encoder not responding")
    reset = robot.reset
    robot.reset = lambda: (reset(), robot.inject_fault("disc 3 encoder not responding"))
    status = nav.cmd("START_UP")
    assert status.code == Status.HARDWARE_FAILURE and "encoder" in status.status_string


def test_start_up_resets_a_fault_that_has_gone_and_homes(rig):
    nav, _, robot, _ = rig
    robot.inject_fault("link to the PLC lost (it came back)")
    assert nav.cmd("START_UP").code == Status.OK and robot.homed and robot.fault is None


def test_scenario_calibration_error(rig):
    nav, *_ = rig
    nav.cmd("START_UP")
    nav.cmd("CALIBRATION")
    bad = IMAGE_FROM_BASE.copy()
    bad[:3, :3] *= 2.0
    nav.transform("CLB", bad)
    assert nav.wait("CALIBRATION").code == Status.CONFIG_ERROR


def test_scenario_targeting_without_calibration(rig):
    nav, *_ = rig
    nav.cmd("START_UP")
    nav.cmd("PLANNING")
    assert nav.cmd("TARGETING").code == Status.NOT_READY


def test_scenario_target_out_of_range(rig):
    nav, controller, *_ = rig
    calibrated(nav)
    status = send_target(nav, [60.0, 0.0, -190.0])
    assert status.code == Status.CONFIG_ERROR and "reach" in status.status_string
    assert controller.plan is None


def _start_slow_move(nav, controller):
    calibrated(nav)
    assert send_target(nav, [15.0, -12.0, -210.0]).code == Status.OK
    controller.robot.clock.speed = 1.0  # 6.5 s of positioner motion: each test stops it long before
    nav.n += 1
    nav.send(pyigtl.StringMessage("MOVE_TO_TARGET", device_name=f"CMD_{nav.n}"))
    nav.wait(f"ACK_{nav.n}")
    wait_until(controller.robot.is_moving, 3.0, "the move starting")


def test_scenario_stop_during_operation(rig):
    nav, controller, robot, _ = rig
    _start_slow_move(nav, controller)
    assert nav.cmd("STOP").code == Status.OK
    q = robot.read_joints()
    time.sleep(0.2)  # real time: the robot must stay where it stopped while the clock runs
    assert not robot.is_moving()
    np.testing.assert_array_equal(robot.read_joints(), q)
    assert not np.allclose(q, controller.plan.joints)


def test_scenario_emergency_stop_during_operation(rig):
    nav, controller, robot, _ = rig
    _start_slow_move(nav, controller)
    assert nav.cmd("EMERGENCY").code == Status.OK
    assert robot.estop_latched and not robot.is_moving()
    q = robot.read_joints()
    refused = nav.cmd("MOVE_TO_TARGET")
    assert refused.code == Status.ACCESS_DENIED
    time.sleep(0.1)  # real time: nothing may move while the clock runs
    np.testing.assert_array_equal(robot.read_joints(), q)
    assert nav.cmd("START_UP").code == Status.OK and not robot.estop_latched


def test_scenario_move_without_target(rig):
    nav, *_ = rig
    calibrated(nav)
    assert nav.cmd("MOVE_TO_TARGET").code == Status.NOT_READY


def test_scenario_command_in_manual_is_refused_and_robot_does_not_move(rig):
    nav, controller, robot, _ = rig
    calibrated(nav)
    assert send_target(nav, [5.0, 5.0, -190.0]).code == Status.OK
    assert nav.cmd("MANUAL").code == Status.OK
    q = robot.read_joints()
    assert nav.cmd("MOVE_TO_TARGET").code == Status.MANUAL_MODE
    assert send_target(nav, [2.0, 2.0, -190.0]).code == Status.MANUAL_MODE
    time.sleep(0.1)  # real time: nothing may move while the clock runs
    np.testing.assert_array_equal(robot.read_joints(), q)
    assert controller.phase is Phase.MANUAL


def test_scenario_hardware_error_during_operation(rig):
    nav, controller, robot, _ = rig
    _start_slow_move(nav, controller)
    nav.drain()
    robot.inject_fault("motor 5 overcurrent")
    status = nav.wait("MOVE_TO_TARGET")
    assert status.code == Status.HARDWARE_FAILURE and "overcurrent" in status.status_string
    assert not robot.is_moving()
    nav.query("CURRENT_STATUS")
    assert nav.wait("MOVE_TO_TARGET").code == Status.HARDWARE_FAILURE


def test_reachable_target_agrees_with_trusbot_plan(rig, capsys):
    nav, controller, *_ = rig
    calibrated(nav)
    target = np.array([18.0, 5.0, -190.0])  # beyond 15.6 mm: one IK branch only
    assert send_target(nav, target).code == Status.OK
    reach = nav.wait("REACHABLE_TARGET").matrix
    assert main(["plan", "--target", *map(str, target), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(list(doc["joints"].values()), controller.plan.joints, atol=1e-9)
    np.testing.assert_allclose(reach[:3, 3], to_image(target), atol=1e-3)
    np.testing.assert_allclose(reach[:3, 2], IMAGE_FROM_BASE[:3, :3] @ doc["direction"], atol=1e-5)


def _raw(port):
    s = socket.create_connection(("127.0.0.1", port), timeout=2)
    return s


def _raw_header(mtype, device, body, crc=None, size=None):
    return struct.pack("> H 12s 20s I I Q Q", 1, mtype.encode(), device.encode(), 0, 0,
                       len(body) if size is None else size, CRC64(body) if crc is None else crc)


def served(port) -> bool:
    """Whether a new navigator on ``port`` is answered (CURRENT_STATUS of a fresh session)."""
    nav = Nav(port)
    try:
        nav.query("CURRENT_STATUS")
        m = nav.client.wait_for_message("UNDEFINED", 1.0)
        return m is not None and m.code == Status.OK
    finally:
        nav.close()


def _still_serving(port):
    """A new navigator is served. The server may not yet have seen the previous link close (it
    then refuses the newcomer: one navigator at a time), so try until it is served or 5 s pass
    (on a loaded machine the first attempt raced the server's read of the closed link)."""
    return wait_until(lambda: served(port), 5.0, "a new navigator served")


def test_malformed_messages_are_dropped_and_the_link_keeps_working(rig):
    nav, _, _, server = rig
    nav.close()
    s = _raw(server.port)
    good = pack(pyigtl.StringMessage("", device_name="CURRENT_STATUS"))
    body = struct.pack("> H H", 3, 0)
    s.sendall(_raw_header("STRING", "CURRENT_STATUS", body, crc=12345) + body)       # wrong CRC
    t = b"\0" * 20
    s.sendall(_raw_header("TRANSFORM", "TGT_9", t) + t)                              # truncated content
    s.sendall(_raw_header("BOGUS", "X", body) + body)                                # unknown type
    bad_name = struct.pack("> H 12s 20s I I Q Q", 1, b"STRING", b"CUR\xffRENT", 0, 0, len(body), CRC64(body))
    s.sendall(bad_name + body)                                                       # not ASCII
    s.sendall(good)
    s.settimeout(3)
    data = b""
    while len(data) < 58:
        data += s.recv(4096)
    assert data[2:14].rstrip(b"\0") == b"STATUS"
    s.close()
    assert _still_serving(server.port)


def test_oversized_and_truncated_messages_close_only_that_link(rig):
    nav, _, _, server = rig
    nav.close()
    s = _raw(server.port)
    s.sendall(_raw_header("STRING", "CURRENT_STATUS", b"", size=10**9))
    s.settimeout(3)
    assert s.recv(10) == b""  # the server closed this link
    s.close()
    s = _raw(server.port)
    s.sendall(_raw_header("STRING", "CURRENT_STATUS", b"", size=40)[:30])
    s.close()
    assert _still_serving(server.port)


def test_client_that_drops_and_reconnects_is_served_again_from_start_up(rig):
    nav, _, _, server = rig
    assert nav.cmd("START_UP").code == Status.OK
    nav.close()
    again = Nav(server.port)
    try:
        assert again.cmd("PLANNING").code == Status.ACCESS_DENIED  # a new session starts fresh
        assert again.cmd("START_UP").code == Status.OK
        assert again.cmd("PLANNING").code == Status.OK
    finally:
        again.close()


def test_link_loss_during_a_move_stops_motion(rig):
    nav, controller, robot, server = rig
    _start_slow_move(nav, controller)
    planned = controller.plan.joints
    nav.close()
    wait_until(lambda: not robot.is_moving(), 3.0, "motion stopping after the link loss")
    assert not np.allclose(robot.read_joints(), planned)
    assert controller.phase is Phase.UNDEFINED and controller.plan is None and controller.image_from_base is None


def test_heartbeat_rule_stops_a_move_when_the_client_goes_silent():
    robot = VirtualRobot(scenario="ideal", rng=1, clock=WallClock(speed=400.0))
    controller = BRPController(robot)
    with BRPServer(controller, port=0, tick_s=0.005, heartbeat_s=0.4) as server:
        nav = Nav(server.port)
        try:
            _start_slow_move(nav, controller)
            planned = controller.plan.joints
            wait_until(lambda: not robot.is_moving(), 3.0, "the heartbeat rule stopping the move")
            assert not np.allclose(robot.read_joints(), planned)  # stopped, not arrived
        finally:
            nav.close()


def test_transition_table_is_explicit_and_safe():
    assert TRANSITIONS[Phase.EMERGENCY] == {Phase.START_UP, Phase.EMERGENCY}
    assert Phase.MOVE_TO_TARGET not in TRANSITIONS[Phase.MANUAL]
    assert all(Phase.EMERGENCY in allowed and Phase.STOP in TRANSITIONS[p] or p is Phase.EMERGENCY
               for p, allowed in TRANSITIONS.items())
    assert all(Phase.MOVE_TO_TARGET not in allowed for p, allowed in TRANSITIONS.items()
               if p not in (Phase.TARGETING, Phase.MOVE_TO_TARGET))


def test_status_message_round_trip_through_pyigtl():
    raw = pack(status_message("TARGET", Status.CONFIG_ERROR, "TARGET", "tilt 26° exceeds"))
    header = pyigtl.MessageBase.parse_header(raw[:58])
    m = pyigtl.MessageBase.create_message("STATUS")
    m.unpack(header, raw[58:])
    assert (m.code, m.error_name, m.status_string) == (10, "TARGET", "tilt 26 deg exceeds")


def test_serve_cli_refuses_bad_options(capsys):
    assert main(["serve", "--speed", "0"]) == 2
    assert "speed" in capsys.readouterr().err


def test_trusbot_serve_command_serves_and_stops_cleanly():
    """``serve --port 0`` listens on a free port it names (before: a port found free here, then
    released for serve to take, was taken by another test's server meanwhile on a loaded machine;
    this navigator then spoke to that server and got 13 for START_UP)."""
    import queue
    import re
    import signal
    import subprocess
    import sys
    import threading

    proc = subprocess.Popen([sys.executable, "-m", "trusbot", "serve", "--port", "0", "--speed", "100"],
                            stderr=subprocess.PIPE, text=True)
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in proc.stderr], daemon=True).start()
    said = []
    try:
        port = None
        while port is None:
            said.append(lines.get(timeout=90))  # a bound: at load 15 the start took over 20 s
            m = re.search(r"BRP robot .* on 127\.0\.0\.1:(\d+)", said[-1])
            port = int(m.group(1)) if m else None
        nav = Nav(port)
        assert nav.cmd("START_UP", timeout=10).code == Status.OK
        nav.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0


def test_one_plan_gets_one_radius_from_the_cli_the_brp_server_and_the_demo(rig, tmp_path, capsys):
    """The same plan asked three ways (``trusbot plan``, a BRP ``TGT_``, the demo's chain) gets one
    95 % radius. A calibration whose parameters are known to 1e-6 leaves the encoders' quantisation
    as the budget's main term (~0.006 mm): the BRP server used to leave it out (0.000 mm)."""
    import json

    from trusbot.cli import main
    from trusbot.io import write_calibration
    from trusbot.params import Calibration
    from trusbot.uncertainty import ALL_PARTS, plan_with_budget
    nav, controller, robot, _ = rig
    tight = Calibration(meta={"covariance": {p: (1e-12 * np.eye(len(n))).tolist() for p, n in ALL_PARTS.items()},
                              "residual_sigma_mm": {"top": 0.015, "bottom": 0.015},
                              "residual_dof": {"top": 200.0, "bottom": 200.0}})
    write_calibration(tmp_path / "tight.json", tight)
    controller.calibration = tight
    target = np.array([6.0, 4.0, -195.0])
    assert main(["plan", "--target", *map(str, target), "--params", str(tmp_path / "tight.json"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    cli, planned = doc["tip_error_mm"], np.array(list(doc["joints"].values()))
    calibrated(nav)
    robot.move_joints(np.append(planned[:7], 0.0))  # the BRP server plans from where the robot is
    assert send_target(nav, target).code == Status.OK
    nav.wait("REACHABLE_TARGET")
    brp = float(nav.wait("TIP_ERROR_95_MM").string)
    np.testing.assert_allclose(controller.plan.joints, planned, atol=1e-9)  # the same plan
    demo = float(plan_with_budget(target, geometry=robot.geometry, calibration=tight, current=robot.read_joints(),
                                  joint_resolution=robot.resolution).budget.radius_mm)
    assert cli > 0.004  # the encoders are in
    assert brp == pytest.approx(cli, abs=1e-3) and demo == pytest.approx(cli, rel=1e-9)
