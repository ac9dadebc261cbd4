"""A BRP controller over the twin on its manual clock, watched for the safety invariants.

The controller sees only :class:`Watched`, a :class:`~trusbot.drivers.robot_driver.RobotDriver`
that is not the twin (no ``advance``, no twin attribute), so a test through it also
shows that BRP depends on the driver interface alone.
"""

import numpy as np
import pyigtl

from trusbot.igtl import BRPController, Status
from trusbot.igtl.messages import pack
from trusbot.safety import INSERTED_TOLERANCE_MM, check_move
from trusbot.twin import VirtualRobot


class Watched:
    """A RobotDriver that forwards to the twin and checks every accepted move."""

    def __init__(self, twin):
        self._twin = twin
        self.moves = []
        self.violations = []

    geometry = property(lambda self: self._twin.geometry)
    resolution = property(lambda self: self._twin.drive.resolution())
    homed = property(lambda self: self._twin.homed)
    estop_latched = property(lambda self: self._twin.estop_latched)
    fault = property(lambda self: self._twin.fault)

    def home(self, *, wait=True):
        self._twin.home(wait=wait)

    def move_joints(self, target, *, wait=True):
        current = self._twin.read_joints()
        duration = self._twin.move_joints(target, wait=wait)
        try:  # the twin accepted it: the rules must accept it too
            check_move(current, target, self._twin.geometry, self._twin.drive.resolution())
        except ValueError as exc:
            self.violations.append(f"accepted a move the rules refuse: {exc}")
        self.moves.append((current, np.array(target, float)))
        return duration

    def read_joints(self):
        return self._twin.read_joints()

    def is_moving(self):
        return self._twin.is_moving()

    def wait(self, timeout_s=None):
        self._twin.wait(timeout_s)

    def stop(self):
        self._twin.stop()

    def emergency_stop(self):
        self._twin.emergency_stop()

    def reset(self):
        self._twin.reset()

    def close(self):
        self._twin.close()


class Rig:
    """Controller + watched twin; ``send`` a message, ``run`` simulated time."""

    def __init__(self, seed=0, twin=None, calibration=None, driver=Watched):
        self.twin = twin or VirtualRobot(scenario="ideal", rng=seed)
        self.driver = driver(self.twin)
        self.controller = BRPController(self.driver, calibration=calibration)
        self.last = self.twin.read_joints()
        self.readings = [self.last]
        self.violations = self.driver.violations
        self.n = 0

    # ---------------------------------------------------------------- messages
    def _check_replies(self, out, where):
        for m in out:
            pack(m)  # every reply can be sent
            if m.message_type == "TRANSFORM" and not np.all(np.isfinite(m.matrix)):
                self.violations.append(f"{where}: non-finite TRANSFORM {m.device_name}")
        return out

    def send(self, message):
        out = self.controller.handle(message)
        self._observe()
        return self._check_replies(out, f"reply to {message.device_name}")

    def cmd(self, phase):
        self.n += 1
        return self.send(pyigtl.StringMessage(phase, device_name=f"CMD_{self.n}"))

    def string(self, name, text=""):
        return self.send(pyigtl.StringMessage(text, device_name=name))

    def transform(self, kind, matrix):
        self.n += 1
        return self.send(pyigtl.TransformMessage(np.asarray(matrix, float), device_name=f"{kind}_{self.n}"))

    def target(self, base_point, image_from_base=np.eye(4)):
        T = np.eye(4)
        T[:3, 3] = (image_from_base @ np.append(base_point, 1.0))[:3]
        return self.transform("TGT", T)

    # ---------------------------------------------------------------- time
    def _observe(self):
        q = self.twin.read_joints()
        a = self.last
        if max(a[7], q[7]) > INSERTED_TOLERANCE_MM and np.any(a[:6] != q[:6]):
            self.violations.append(f"probe/positioner moved with the needle at {max(a[7], q[7]):.3f} mm: "
                                   f"{a[:6]} -> {q[:6]}")
        self.last = q
        self.readings.append(q)

    def run(self, seconds, dt=0.25):
        """Let ``seconds`` of simulated time pass, ticking the controller; return what it broadcast."""
        out = []
        end = self.twin.time_s + seconds
        while self.twin.time_s < end - 1e-12:
            step = min(dt, end - self.twin.time_s)
            change = getattr(self.twin, "next_change_s", lambda: None)()
            if change is not None and change > self.twin.time_s:
                step = min(step, change - self.twin.time_s)  # see every segment's end pose
            self.twin.advance(step)
            self._observe()
            out += self._check_replies(self.controller.tick(step), "broadcast")
        return out

    def run_until(self, name, limit_s=120.0, dt=0.25):
        """Run until a message named ``name`` is broadcast; return it (None if none within the limit)."""
        t_end = self.twin.time_s + limit_s
        while self.twin.time_s < t_end:
            for m in self.run(dt, dt):
                if m.device_name == name:
                    return m
        return None


def status(out, name):
    found = [m for m in out if m.message_type == "STATUS" and m.device_name == name]
    return found[-1] if found else None


def ready_to_target(rig, image_from_base=np.eye(4)):
    """START_UP (homed), PLANNING, CALIBRATION with a registration, TARGETING."""
    started = status(rig.cmd("START_UP"), "START_UP")  # None: it follows when homing ends
    assert (started or rig.run_until("START_UP")).code == Status.OK
    assert status(rig.cmd("PLANNING"), "PLANNING").code == Status.OK
    assert status(rig.cmd("CALIBRATION"), "CALIBRATION").code == Status.OK
    assert status(rig.transform("CLB", image_from_base), "CALIBRATION").code == Status.OK
    assert status(rig.cmd("TARGETING"), "TARGETING").code == Status.OK


def moving(seed, target=(10.0, -8.0, -200.0), run_s=0.0, **rig_options):
    """A rig whose MOVE_TO_TARGET to ``target`` (base frame, mm) has run ``run_s`` simulated s."""
    rig = Rig(seed=seed, **rig_options)
    ready_to_target(rig)
    assert status(rig.target(target), "TARGET").code == Status.OK
    assert status(rig.cmd("MOVE_TO_TARGET"), "MOVE_TO_TARGET") is None  # the status follows
    rig.run(run_s)
    return rig
