"""``trusbot serve --robot ads://...``: 3D Slicer's BRP workphases driving the PLC simulator.

The simulator runs in this process (its twin on a wall clock, 50× real time); ``trusbot
serve`` runs in its own, as in the lab; a pyigtl client plays the navigation software.
"""

import queue
import re
import signal
import subprocess
import sys
import threading

import numpy as np
import pytest

pyigtl = pytest.importorskip("pyigtl")
pytest.importorskip("pyads")

from trusbot.drivers.plc_interface import name  # noqa: E402
from trusbot.igtl import Status  # noqa: E402
from trusbot.sim import SimServer  # noqa: E402
from trusbot.twin import VirtualRobot, WallClock  # noqa: E402

IMAGE_FROM_BASE = np.array([[0.0, -1.0, 0.0, 12.0], [1.0, 0.0, 0.0, -30.0],
                            [0.0, 0.0, 1.0, 250.0], [0.0, 0.0, 0.0, 1.0]])


class Nav:
    """The navigation side: BRP over pyigtl."""

    def __init__(self, port):
        self.client = pyigtl.OpenIGTLinkClient("127.0.0.1", port)
        self.n = 0

    def wait(self, name, timeout=10.0):
        m = self.client.wait_for_message(name, timeout)
        assert m is not None, f"no {name} within {timeout} s"
        return m

    def cmd(self, phase, timeout=10.0):
        self.n += 1
        self.client.get_latest_messages()
        assert self.client.send_message(pyigtl.StringMessage(phase, device_name=f"CMD_{self.n}"), wait=True)
        assert self.wait(f"ACK_{self.n}").string == phase
        return self.wait(phase, timeout)

    def transform(self, name, matrix):
        self.n += 1
        self.client.get_latest_messages()
        assert self.client.send_message(pyigtl.TransformMessage(matrix, device_name=f"{name}_{self.n}"),
                                        wait=True)
        return self.wait(f"ACK_{self.n}")


@pytest.fixture
def rig(plc_kind):
    sim = SimServer(VirtualRobot(scenario="ideal", rng=5, clock=WallClock(speed=50.0)), plc=plc_kind,
                    watchdog_timeout_s=3.0).start()
    serve = subprocess.Popen([sys.executable, "-m", "trusbot", "serve", "--robot", sim.ads_url, "--port", "0"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in serve.stderr], daemon=True).start()
    port = None
    try:
        while port is None:
            line = lines.get(timeout=90)  # a bound: at load 15 serve took over 20 s to start
            m = re.search(r"on 127\.0\.0\.1:(\d+)", line)
            port = int(m.group(1)) if m else None
        nav = Nav(port)
        yield nav, sim
        nav.client.stop()
    finally:
        serve.send_signal(signal.SIGTERM)
        try:
            serve.wait(timeout=10)
        except subprocess.TimeoutExpired:
            serve.kill()
        sim.close()


def _targeting(nav):
    assert nav.cmd("START_UP", timeout=20).code == Status.OK  # homes the PLC's robot over ADS
    assert nav.cmd("PLANNING").code == Status.OK
    assert nav.cmd("CALIBRATION").code == Status.OK
    nav.transform("CLB", IMAGE_FROM_BASE)
    assert nav.wait("CALIBRATION").code == Status.OK
    assert nav.cmd("TARGETING").code == Status.OK


def _target(nav, base_point):
    T = np.eye(4)
    T[:3, 3] = (IMAGE_FROM_BASE @ np.append(base_point, 1.0))[:3]
    nav.transform("TGT", T)
    return nav.wait("TARGET"), T


def test_normal_operation_drives_the_plc(rig):
    nav, sim = rig
    _targeting(nav)
    status, T = _target(nav, [6.0, 4.0, -195.0])
    assert status.code == Status.OK
    assert nav.cmd("MOVE_TO_TARGET", timeout=30).code == Status.OK
    assert sim.robot.read_joints()[7] > 10.0  # the twin behind the PLC has the needle in
    nav.client.send_message(pyigtl.StringMessage("", device_name="CURRENT_POSITION"), wait=True)
    np.testing.assert_allclose(nav.wait("CURRENT_POSITION").matrix[:3, 3], T[:3, 3], atol=1e-2)
    nav.client.send_message(pyigtl.StringMessage("", device_name="RETRACT_NEEDLE"), wait=True)
    assert nav.wait("RETRACT_NEEDLE", timeout=20).code == Status.OK
    assert sim.robot.read_joints()[7] == 0.0


def test_a_drive_fault_during_the_move_reaches_slicer(rig):
    nav, sim = rig
    _targeting(nav)
    assert _target(nav, [15.0, -12.0, -210.0])[0].code == Status.OK
    sim.inject("drive_fault", "5")
    status = nav.cmd("MOVE_TO_TARGET", timeout=30)
    assert status.code == Status.HARDWARE_FAILURE and "axis 5" in status.status_string, status.status_string


def test_emergency_latches_the_plc(rig):
    nav, sim = rig
    _targeting(nav)
    assert _target(nav, [15.0, -12.0, -210.0])[0].code == Status.OK
    assert nav.cmd("EMERGENCY").code == Status.OK
    assert sim.plc.table.get(name("bEStopLatched")) and not sim.robot.is_moving()  # the PLC latched it
    assert nav.cmd("MOVE_TO_TARGET").code == Status.ACCESS_DENIED
    assert nav.cmd("START_UP", timeout=20).code == Status.OK and not sim.plc.table.get(name("bEStopLatched"))


@pytest.mark.parametrize("url, match", [("ads://nope", "malformed"), ("plc://1", "expected 'twin' or ads://")])
def test_serve_refuses_a_bad_robot_address(url, match):
    r = subprocess.run([sys.executable, "-m", "trusbot", "serve", "--robot", url, "--port", "0"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and match in r.stderr and "Traceback" not in r.stderr


def test_a_fault_that_refuses_the_next_step_is_a_hardware_failure():
    """A drive fault between the controller's fault check and its next step (a PLC races so)."""
    from trusbot.errors import HardwareFault
    from trusbot.igtl import BRPController

    class FaultOnSecondMove:
        def __init__(self, twin):
            self.twin, self.moves = twin, 0

        def __getattr__(self, name):
            return getattr(self.twin, name)

        def move_joints(self, q, *, wait=True):
            self.moves += 1
            if self.moves == 2:
                raise HardwareFault("drive of axis 5 faulted")
            return self.twin.move_joints(q, wait=wait)

    twin = VirtualRobot(scenario="ideal", rng=5)
    brp = BRPController(FaultOnSecondMove(twin))
    out = []

    def send(message):
        out.extend(brp.handle(message))
        for _ in range(50):
            twin.advance(1.0)
            out.extend(brp.tick(0.01))

    for i, phase in enumerate(["START_UP", "PLANNING", "CALIBRATION"], 1):
        send(pyigtl.StringMessage(phase, device_name=f"CMD_{i}"))
    send(pyigtl.TransformMessage(IMAGE_FROM_BASE, device_name="CLB_4"))
    send(pyigtl.StringMessage("TARGETING", device_name="CMD_5"))
    T = np.eye(4)
    T[:3, 3] = (IMAGE_FROM_BASE @ np.array([15.0, -12.0, -210.0, 1.0]))[:3]
    send(pyigtl.TransformMessage(T, device_name="TGT_6"))
    out.clear()
    send(pyigtl.StringMessage("MOVE_TO_TARGET", device_name="CMD_7"))
    final = [m for m in out if m.device_name == "MOVE_TO_TARGET"]
    assert final and final[-1].code == Status.HARDWARE_FAILURE and "axis 5" in final[-1].status_string


def test_after_a_link_drop_serve_keeps_answering_and_start_up_recovers(rig):
    """Case 3: after a 1-s link drop serve was dead: EMERGENCY 18 without an ACK, START_UP failing
    for more than 120 s. Now: the move's status names the fault, Slicer's queries are answered
    while the link is down, EMERGENCY is acknowledged, and START_UP recovers once it is back."""
    import time
    nav, sim = rig
    _targeting(nav)
    assert _target(nav, [15.0, -12.0, -210.0])[0].code == Status.OK
    sim.robot.clock.speed = 2.0  # 3 s of positioner motion (at 50x 0.13 s, which a loaded machine could
    nav.n += 1                   # let end before the link dropped)
    nav.client.get_latest_messages()
    assert nav.client.send_message(pyigtl.StringMessage("MOVE_TO_TARGET", device_name=f"CMD_{nav.n}"), wait=True)
    nav.wait(f"ACK_{nav.n}")
    sim.inject("link_drop", "1.5")
    status = nav.wait("MOVE_TO_TARGET", timeout=20)
    sim.robot.clock.speed = 50.0
    assert status.code == Status.HARDWARE_FAILURE and "link" in status.status_string, status.status_string
    nav.client.send_message(pyigtl.StringMessage("", device_name="CURRENT_STATUS"), wait=True)
    assert nav.wait("MOVE_TO_TARGET").code == Status.HARDWARE_FAILURE  # answered, with the fault
    assert nav.cmd("EMERGENCY", timeout=20).code in (Status.OK, Status.HARDWARE_FAILURE)  # its ACK came
    deadline = time.monotonic() + 30
    while True:  # the operator tries START_UP until the link is back
        result = nav.cmd("START_UP", timeout=30)
        if result.code == Status.OK or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    assert result.code == Status.OK, result.status_string
    assert sim.robot.homed and sim.robot.read_joints()[7] == 0.0
