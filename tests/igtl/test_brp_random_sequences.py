"""Randomized command sequences against the BRP controller (seeded, bounded in time).

Each sequence drives the controller over a watched twin (:mod:`brp_harness`) with
random commands, registrations, targets (reachable, unreachable, at the Δ limit),
queries, retractions, faults and ends of session, with simulated time passing in
between. Invariants, checked on every step:

- no exception escapes the controller;
- every move the driver accepts passes :func:`trusbot.safety.check_move`, and no
  probe or positioner joint changes between two readings while the needle is in;
- every reply can be sent, and no TRANSFORM holds a NaN;
- a MOVE_TO_TARGET that started completes (STATUS 1) unless STOP, EMERGENCY,
  MANUAL, RETRACT_NEEDLE, a phase change, a fault or the end of the session
  interrupted it: never refused halfway.
"""

import numpy as np
import pytest

pyigtl = pytest.importorskip("pyigtl")

from brp_harness import Rig  # noqa: E402
from trusbot.igtl import Phase, Status  # noqa: E402
from trusbot.kinematics.stage_fk import stage_fk  # noqa: E402
from trusbot.params import RobotGeometry  # noqa: E402

SEQUENCES = 240
STEPS = 24
_PHASES = [p.value for p in Phase] + ["BOGUS", "ST\u00c4RT_UP", ""]


def _rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _registration(rng):
    T = np.eye(4)
    if rng.random() < 0.7:
        T[:3, :3] = _rotation(rng)
        T[:3, 3] = rng.uniform(-100, 100, 3)
    elif rng.random() < 0.5:
        T[:3, :3] *= 2.0                                  # not rigid
    return T


def _base_target(rng):
    kind = rng.random()
    if kind < 0.5:                                        # reachable
        r, a = 15 * np.sqrt(rng.random()), rng.uniform(0, 2 * np.pi)
        return [r * np.cos(a), r * np.sin(a), rng.uniform(-215, -185)]
    if kind < 0.7:                                        # at the 50° limit of Δ
        g = RobotGeometry()
        theta1 = rng.uniform(-np.pi, np.pi)
        xy = stage_fk(np.array([theta1, theta1 + g.top.delta_limits_rad[1] - rng.uniform(0, 2e-5)]), g.top)
        return [xy[0], xy[1], rng.uniform(-215, -185)]
    return rng.uniform([-80, -80, -300], [80, 80, -100])  # mostly out of reach


class Sequence:
    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)
        self.rig = Rig(seed=seed)
        self.registration = np.eye(4)
        self.moving = False                               # a MOVE_TO_TARGET started and not ended
        self.fault = False

    def interrupted(self):
        self.moving = False

    def watch(self, out, where):
        for m in out:
            if m.message_type != "STATUS" or m.device_name != "MOVE_TO_TARGET":
                continue
            if m.code == Status.OK:
                self.moving = False
            elif self.moving and not (m.code == Status.HARDWARE_FAILURE and self.fault):
                self.rig.violations.append(f"{where}: MOVE_TO_TARGET refused halfway ({m.code}): "
                                           f"{m.status_string}")
                self.moving = False
            elif m.code == Status.HARDWARE_FAILURE:
                self.moving = False

    def command(self, phase):
        before = self.rig.controller.phase
        out = self.rig.cmd(phase)
        accepted = self.rig.controller.phase.value == phase and (phase != before.value or phase in
                                                                  ("MOVE_TO_TARGET", "START_UP"))
        if phase == "EMERGENCY" or (accepted and phase != "MOVE_TO_TARGET") or (
                accepted and before is Phase.MOVE_TO_TARGET):
            self.interrupted()
        if accepted and phase == "MOVE_TO_TARGET":
            started = not [m for m in out if m.message_type == "STATUS" and m.device_name == "MOVE_TO_TARGET"]
            self.moving = started
        self.watch(out, f"CMD {phase}")

    def forward(self):
        """The next step of a navigator that means well (so sequences reach insertions)."""
        rig, c = self.rig, self.rig.controller
        if c.phase is Phase.CALIBRATION and c.image_from_base is None:
            self.registration = _registration(self.rng)
            self.registration[:3, :3] = np.linalg.qr(self.registration[:3, :3])[0] * [1, 1, 1]
            if np.linalg.det(self.registration[:3, :3]) < 0:
                self.registration[:3, 0] *= -1
            self.watch(rig.transform("CLB", self.registration), "CLB")
        elif c.phase is Phase.TARGETING and c.plan is None:
            self.watch(rig.target(_base_target(self.rng), self.registration), "TGT")
        else:
            nxt = {Phase.UNDEFINED: "START_UP", Phase.START_UP: "PLANNING", Phase.PLANNING: "CALIBRATION",
                   Phase.CALIBRATION: "TARGETING", Phase.TARGETING: "MOVE_TO_TARGET",
                   Phase.MOVE_TO_TARGET: "TARGETING", Phase.STOP: "START_UP", Phase.MANUAL: "START_UP",
                   Phase.EMERGENCY: "START_UP"}[c.phase]
            self.command(nxt)
            if nxt in ("START_UP", "MOVE_TO_TARGET"):
                self.watch(rig.run(float(self.rng.choice([1.0, 5.0, 30.0]))), "tick")

    def step(self):
        rng, rig = self.rng, self.rig
        r = rng.random()
        if r < 0.15:
            self.command(str(rng.choice(_PHASES)))
        elif r < 0.45:
            self.forward()
        elif r < 0.50:
            self.registration = _registration(rng)
            self.watch(rig.transform("CLB", self.registration), "CLB")
        elif r < 0.60:
            self.watch(rig.target(_base_target(rng), self.registration), "TGT")
        elif r < 0.66:
            self.watch(rig.string(str(rng.choice(["CURRENT_POSITION", "CURRENT_STATUS", "UNKNOWN"]))), "query")
        elif r < 0.70:
            self.interrupted()
            self.watch(rig.string("RETRACT_NEEDLE"), "RETRACT_NEEDLE")
        elif r < 0.715:
            self.fault = True
            rig.twin.inject_fault("random drive fault")
        elif r < 0.73:
            self.interrupted()
            rig.controller.end_session("random end of session")
        else:
            self.watch(rig.run(float(rng.choice([0.1, 0.5, 2.0, 8.0, 25.0]))), "tick")

    def settle(self):
        """Run until nothing moves; a move still pending must then have completed."""
        for _ in range(40):
            self.watch(self.rig.run(5.0), "settle")
            if self.rig.controller._motion is None and not self.rig.twin.is_moving():
                break
        if self.moving:
            self.rig.violations.append("a MOVE_TO_TARGET started, was not interrupted, and never completed")


@pytest.mark.parametrize("block", range(4))
def test_random_command_sequences_keep_every_invariant(block):
    completed = 0
    for seed in range(block * SEQUENCES // 4, (block + 1) * SEQUENCES // 4):
        seq = Sequence(seed)
        for i in range(STEPS):
            try:
                seq.step()
            except Exception as exc:  # the invariant: nothing escapes
                pytest.fail(f"sequence {seed}, step {i}: {type(exc).__name__}: {exc}")
        seq.settle()
        assert seq.rig.violations == [], f"sequence {seed}: {seq.rig.violations[:3]}"
        completed += sum(1 for m in seq.rig.driver.moves if m[1][7] > 1.0)
    assert completed > 0  # the sequences do reach insertions
