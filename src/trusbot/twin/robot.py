"""The virtual robot: true parameters, homing, encoders, timed motion, interlocks.

It is commanded in joint values (what a controller sends), moves by its true
model (the truth's errors plus the scenario's unmodeled effects), and is measured
by an :class:`~trusbot.trackers.optical.OpticalTracker`. It implements
:class:`trusbot.drivers.robot_driver.RobotDriver`, so a hardware driver can take its place.

Time is the twin's own (:mod:`trusbot.twin.clock`): a manual clock that tests and
experiments advance, or the wall clock × a speed for ``serve``.

Rules it keeps, beyond :func:`trusbot.safety.check_move`:

- Homing (:meth:`VirtualRobot.home`) drives every joint to its limit switch and then
  to switch + offset: first the needle insertion alone (a retraction), then, with
  the needle out, the other seven joints together.
- Before homing (at power-up, and after :meth:`~VirtualRobot.reset`) only a
  needle-only retraction may move; the pose at power-up is physically possible
  (inside the joint limits and short of the true singular Δ).
- A command inside the limits ends inside them: the drive stops at the nearest
  encoder count inside the limits.

Fault hooks at the axis level, for any PLC program that drives these axes (the Python PLC
of :mod:`trusbot.sim.plc`, the Structured Text one): :meth:`VirtualRobot.inject_fault` (a
drive fault: motion stops), :meth:`VirtualRobot.break_switch` (a homing switch that never
trips), :meth:`VirtualRobot.panel_stop` (the machine's own stop button: the axes stop and
the panel's input :meth:`VirtualRobot.take_panel_stop` is set for the PLC to read).
"""

from __future__ import annotations

import dataclasses
import math
import threading
from dataclasses import dataclass

import numpy as np

from ..drivers.robot_driver import AXIS_SPEEDS
from ..errors import (ConfigError, DriverError, DriverTimeoutError, EmergencyStopError, HardwareFault,
                      MoveNotArrivedError, TrusbotError)
from ..kinematics.assembly import needle_axis
from ..kinematics.needle import needle_tip
from ..kinematics.probe import probe_point
from ..kinematics.robot import joint_limits
from ..kinematics.stage_fk import singularity_margin_rad, stage_fk
from ..params import JOINT_NAMES, STAGE_JOINTS, Calibration, RobotGeometry
from ..randomness import RNGLike, seed_from
from ..safety import check_move, check_unhomed_move
from .clock import Clock, SimulatedClock
from .scenarios import Scenario, get_scenario
from ..trackers.optical import OpticalTracker
from .truth import twin_truth

__all__ = ["DriveConfig", "VirtualRobot", "HardwareFault"]

_DISCS = (*STAGE_JOINTS["top"], *STAGE_JOINTS["bottom"])  # θt1, θt2, θb1, θb2 in the joint vector
_NEEDLE = 7
#: Homing order: the needle insertion alone (retraction), then everything else.
_HOMING_GROUPS = ([_NEEDLE], [0, 1, 2, 3, 4, 5, 6])
_deg = math.radians


@dataclass(frozen=True)
class DriveConfig:
    """Encoders, velocity limits and homing switches of the eight joints.

    Attributes
    ----------
    counts_per_motor_rev : int
        Quadrature counts per motor turn (Maxon ENX16: 1024 lines × 4).
    gear_ratio, belt_ratio : float
        Gearhead (GPX16) and timing-belt reductions between motor and disc.
    linear_mm_per_count : float
        Resolution of the probe and needle translations, mm.
    velocity_limits : tuple of 8 float
        Per joint, rad/s or mm/s.
    switch : tuple of 8 float
        Nominal position of each joint's homing (limit) switch, in
        :data:`~trusbot.params.JOINT_NAMES` order, rad or mm: the discs' by CAD; the
        needle insertion's at its retracted end stop (0 mm).
    home_offset : tuple of 8 float
        Configured offset from each switch to the home pose, rad or mm.
    """

    counts_per_motor_rev: int = 4096
    gear_ratio: float = 29.0
    belt_ratio: float = 3.0
    linear_mm_per_count: float = 0.001
    velocity_limits: tuple[float, ...] = AXIS_SPEEDS
    switch: tuple[float, ...] = (_deg(-10.0), -5.0, _deg(60.0), _deg(100.0), _deg(60.0), _deg(100.0),
                                 _deg(-10.0), 0.0)
    home_offset: tuple[float, ...] = (_deg(10.0), 5.0, _deg(10.0), _deg(10.0), _deg(10.0), _deg(10.0),
                                      _deg(10.0), 0.0)

    def __post_init__(self) -> None:
        if len(self.velocity_limits) != 8 or min(self.velocity_limits) <= 0:
            raise ConfigError("velocity_limits needs 8 positive values (rad/s or mm/s)")
        if self.counts_per_motor_rev <= 0 or self.gear_ratio <= 0 or self.belt_ratio <= 0:
            raise ConfigError("encoder counts and ratios must be > 0")
        if self.linear_mm_per_count <= 0:
            raise ConfigError(f"linear_mm_per_count = {self.linear_mm_per_count} must be > 0 mm")
        for name in ("switch", "home_offset"):
            values = getattr(self, name)
            if len(values) != 8 or not all(math.isfinite(v) for v in values):
                raise ConfigError(f"DriveConfig.{name} needs 8 finite values (rad or mm, JOINT_NAMES order)")
        if self.switch[_NEEDLE] + self.home_offset[_NEEDLE] != 0.0:
            raise ConfigError("the needle insertion must home to 0 mm (retracted): "
                              f"switch + offset = {self.switch[_NEEDLE] + self.home_offset[_NEEDLE]} mm")

    @property
    def disc_rad_per_count(self) -> float:
        return 2.0 * math.pi / (self.counts_per_motor_rev * self.gear_ratio * self.belt_ratio)

    def resolution(self) -> np.ndarray:
        """Joint value of one encoder count, per joint, shape (8,)."""
        rot = self.disc_rad_per_count
        lin = self.linear_mm_per_count
        return np.array([rot, lin, rot, rot, rot, rot, rot, lin])

    def home_joints(self) -> np.ndarray:
        """The joint values at home, shape (8,): each switch plus its offset."""
        return np.add(self.switch, self.home_offset)

    def switch_joints(self) -> np.ndarray:
        """The joint values where the switches trip, shape (8,)."""
        return np.asarray(self.switch, float)


@dataclass
class _Move:
    start: np.ndarray
    target: np.ndarray
    t0: float
    duration: float
    on_end: str | None = None  # "homed", or a fault message (a switch that never tripped)


class VirtualRobot:
    """A simulated robot with its true parameters.

    Parameters
    ----------
    geometry : RobotGeometry
        The designed geometry.
    truth : Calibration
        The true errors (default: the paper's Table 5).
    scenario : Scenario or str
        Unmodeled effects (``"ideal"`` or ``"paper"``).
    tracker : OpticalTracker, optional
    drive : DriveConfig
    rng : int, numpy.random.Generator or None
        Seeds the power-up pose, homing phase, repeatability and (if no tracker is
        given) tracker noise: independent streams of one seed (:mod:`trusbot.randomness`).
    clock : Clock, optional
        The twin's time (default: a :class:`~trusbot.twin.clock.SimulatedClock`,
        advanced by :meth:`advance` and by waiting; ``serve`` passes a
        :class:`~trusbot.twin.clock.WallClock`).
    """

    def __init__(self, geometry: RobotGeometry = RobotGeometry(), truth: Calibration | None = None,
                 scenario: Scenario | str = "ideal", tracker: OpticalTracker | None = None,
                 drive: DriveConfig = DriveConfig(), rng: RNGLike = 0, clock: Clock | None = None) -> None:
        self._geometry = geometry
        self.truth = twin_truth() if truth is None else truth
        self.scenario = get_scenario(scenario) if isinstance(scenario, str) else scenario
        self.drive = drive
        self.clock: Clock = SimulatedClock() if clock is None else clock
        seed = seed_from(rng)
        self.rng = np.random.default_rng(seed)
        self._serial_rng = np.random.default_rng([seed, 3])  # the serial joints' homing phase
        self.tracker = tracker if tracker is not None else OpticalTracker(
            rng=np.random.default_rng([seed, 1]))
        self._lock = threading.RLock()
        self._homed = False
        self._estop = False
        self._fault: str | None = None
        self._dead_switches: set[int] = set()
        self._panel_stop = False
        self._goal: np.ndarray | None = None  # the last commanded move's target, until stopped
        self._moves: list[_Move] = []
        self._true = self.truth  # refined by homing's sub-count phase (see home())
        self._phase = np.zeros(7)  # that phase: θt1, θt2, θb1, θb2, probe α, probe s, needle s0
        self._found: set[int] = set()  # joints whose switch a drive-level homing found (switch_found)
        self._approach = np.ones(4)
        self._repeat = {"top": np.zeros(2), "bottom": np.zeros(2)}
        self._q = self._power_up_pose(np.random.default_rng([seed, 2]))

    def _power_up_pose(self, retry_rng: np.random.Generator) -> np.ndarray:
        """Where the joints are at power-up: near home, in a pose the mechanism can be in.

        Each disc lies within ±0.3 rad of its home, the other joints at home; a
        draw outside the limits or beyond the true singular Δ is drawn again.
        """
        home = self.drive.home_joints()
        mask = np.isin(np.arange(8), _DISCS).astype(float)
        draw = self.rng.uniform(-0.3, 0.3, 8)  # the first draw comes from the robot's own stream
        for _ in range(1000):
            q = self._quantize(home + draw * mask)
            if self._possible(q):
                return q
            draw = retry_rng.uniform(-0.3, 0.3, 8)
        return self._quantize(home)

    def _possible(self, q: np.ndarray) -> bool:
        try:
            check_move(q, q, self.geometry)
            self._check_true_mechanism(q)
        except TrusbotError:
            return False
        return True

    # ------------------------------------------------------------------ driver interface
    @property
    def geometry(self) -> RobotGeometry:
        return self._geometry

    @property
    def resolution(self) -> np.ndarray:
        """One encoder count per joint, rad and mm, (8,) (:meth:`DriveConfig.resolution`)."""
        return self.drive.resolution()

    @property
    def time_s(self) -> float:
        """The twin's simulated time, s."""
        return self.clock.now()

    def home(self, *, wait: bool = True) -> None:
        """Home all eight joints on their switches: the needle first, alone, then the rest.

        Each group drives to its switches, then to switch + offset. The true disc
        switch lies δθ from its CAD angle (the home-offset error the calibration
        identifies); the trip is seen at the next encoder count, so the home is
        found to within one count. The needle retraction is a needle-only move
        (DESIGN.md §9), so no probe or positioner joint moves while it is in.

        Parameters
        ----------
        wait : bool
            Return when homing has ended (else at once; :meth:`is_moving` is True
            and :attr:`homed` False until it ends).

        Raises
        ------
        EmergencyStopError
            The emergency stop is latched.
        HardwareFault
            A fault is present, or (on waiting) a switch never tripped.
        """
        with self._lock:
            if self._estop:
                raise EmergencyStopError("emergency stop is latched: reset() before homing")
            self._check_fault()
            self._halt()
            self._homed = False
            self._draw_homing_phase(range(8))
            q, t0 = self._q.copy(), self.time_s
            switch, home = self.drive.switch_joints(), self._quantize(self.drive.home_joints())
            for group in _HOMING_GROUPS:
                for goal, label in ((switch, "switch"), (home, "home")):
                    nxt = q.copy()
                    nxt[group] = self._quantize(goal)[group]
                    dead = sorted(self._dead_switches & set(group)) if label == "switch" else []
                    if dead:  # the search runs to the far limit of travel, then gives up
                        nxt = q.copy()
                        names = ", ".join(JOINT_NAMES[i] for i in dead)
                        duration = 2.0 * math.pi / min(self.drive.velocity_limits[i] for i in dead)
                        self._moves.append(_Move(q, nxt, t0, duration,
                                                 f"homing: the {names} switch never tripped"))
                        break
                    duration = self._duration(q, nxt)
                    on_end = "homed" if (group is _HOMING_GROUPS[-1] and label == "home") else None
                    self._moves.append(_Move(q, nxt, t0, duration, on_end))
                    q, t0 = nxt, t0 + duration
                else:
                    continue
                break
        if wait:
            self.wait()
            with self._lock:
                if self._estop:
                    raise EmergencyStopError("emergency stop during homing: the robot is not homed")
                if not self._homed:
                    raise DriverError("homing was stopped before it ended: the robot is not homed")

    def _draw_homing_phase(self, joints) -> None:
        """Where within one count the switches of ``joints`` trip at this homing: the truth it leaves.

        The true disc switch lies δθ from its CAD angle (the error the calibration identifies)
        and trips at a sub-count phase; so do the probe's and the needle's (their own stream, so
        the positioner's draws are those of a robot without serial errors). All seven phases
        are drawn; those of ``joints`` are kept.
        """
        phase = self.rng.uniform(0.0, self.drive.disc_rad_per_count, 4)
        res = self.drive.resolution()
        serial = self._serial_rng.uniform(0.0, 1.0, 3) * res[[0, 1, _NEEDLE]]
        joints = set(joints)
        for k, j in enumerate((*_DISCS, 0, 1, _NEEDLE)):
            if j in joints:
                self._phase[k] = (*phase, *serial)[k]
        ph = self._phase
        t, b, p, n = self.truth.top, self.truth.bottom, self.truth.probe, self.truth.needle
        self._true = dataclasses.replace(
            self.truth,
            top=dataclasses.replace(t, dtheta1=t.dtheta1 + ph[0], dtheta2=t.dtheta2 + ph[1]),
            bottom=dataclasses.replace(b, dtheta1=b.dtheta1 + ph[2], dtheta2=b.dtheta2 + ph[3]),
            probe=dataclasses.replace(p, dalpha=p.dalpha + ph[4], ds=p.ds + ph[5]),
            needle=dataclasses.replace(n, ds0=n.ds0 + ph[6]))

    def move_joints(self, target: np.ndarray, *, wait: bool = True) -> float:
        with self._lock:
            if self._estop:
                raise EmergencyStopError("emergency stop is latched: reset() and home() before moving")
            self._check_fault()
            target = np.asarray(target, float).reshape(8)
            current = self.read_joints()
            if not self._homed:
                check_unhomed_move(current, target)
            check_move(current, target, self.geometry, self.drive.resolution())
            self._halt()  # a new command takes over from where the robot is now
            goal = self._quantize_inside(target)
            self._check_true_mechanism(goal)
            duration = self._duration(self._q, goal)
            self._moves.append(_Move(self._q.copy(), goal, self.time_s, duration))
            self._goal = goal
        if wait:
            self.wait()
            self._check_arrived(goal)
        return duration

    def _check_arrived(self, goal: np.ndarray) -> None:
        """A waited move that was stopped (from another thread) did not happen: say so."""
        with self._lock:
            if self._estop:
                raise EmergencyStopError("emergency stop during the move: the robot stopped before its target")
            q = self.read_joints()
            if not np.array_equal(q, goal):
                off = [JOINT_NAMES[i] for i in np.flatnonzero(q != goal)]
                raise MoveNotArrivedError(f"the move was stopped before its target ({', '.join(off)} "
                                          "short of it)", cause="stopped")

    def read_joints(self) -> np.ndarray:
        with self._lock:
            self._finish_if_done()
            if not self._moves:
                return self._q.copy()
            m = self._moves[0]
            s = 1.0 if m.duration <= 0 else min(1.0, max(0.0, (self.time_s - m.t0) / m.duration))
            return self._quantize(m.start + s * (m.target - m.start))

    def is_moving(self) -> bool:
        with self._lock:
            self._finish_if_done()
            return bool(self._moves)

    def wait(self, timeout_s: float | None = None) -> None:
        """Block until the present move (or homing) has ended.

        On the manual clock this advances simulated time to the end. On the wall
        clock it sleeps; ``timeout_s`` (wall seconds) defaults to the remaining
        duration plus 2 s.

        Raises
        ------
        DriverTimeoutError
            The move did not end within ``timeout_s``.
        HardwareFault
            The move ended in a fault (a homing switch that never tripped, an
            injected fault).
        """
        import time as _time
        with self._lock:
            end = self._end_time()
        if end is not None and self.clock.manual:
            self.clock.advance(end - self.time_s)
        elif end is not None:
            speed = getattr(self.clock, "speed", 1.0)
            limit = (max(0.0, end - self.time_s) / speed + 2.0) if timeout_s is None else timeout_s
            deadline = _time.monotonic() + limit
            while self.is_moving():
                left = deadline - _time.monotonic()
                if left <= 0:
                    raise DriverTimeoutError(f"the move did not end within {limit:.3f} s")
                with self._lock:
                    end = self._end_time()
                _time.sleep(min(left, 0.05, max(0.0, (end or 0.0) - self.time_s) / speed + 1e-3))
        with self._lock:
            self._finish_if_done()
            self._check_fault()
            goal = self._goal
        if goal is not None and not self.is_moving():
            self._goal = None  # told once
            self._check_arrived(goal)  # a move that ended short (the panel's stop) did not arrive

    def motion_end_s(self) -> float | None:
        """Simulated time at which all present motion (every homing segment) ends; None when still."""
        with self._lock:
            return self._end_time()

    def _end_time(self) -> float | None:
        self._finish_if_done()
        if not self._moves:
            return None
        m = self._moves[-1]
        return m.t0 + m.duration

    def stop(self) -> None:
        """Stop where the robot is now; an unfinished homing leaves it not homed."""
        with self._lock:
            self._halt()
            self._goal = None

    def _halt(self) -> None:
        q = self.read_joints()
        self._moves = []
        self._q = q

    def emergency_stop(self) -> None:
        with self._lock:
            self._halt()
            self._goal = None
            self._estop = True

    def reset(self) -> None:
        with self._lock:
            self._halt()
            self._goal = None
            self._panel_stop = False
            self._estop = False
            self._fault = None
            self._homed = False
            self._found.clear()

    def close(self) -> None:
        """Nothing to release: the twin lives in this process."""
        self.stop()

    @property
    def homed(self) -> bool:
        with self._lock:
            self._finish_if_done()
            return self._homed

    @property
    def estop_latched(self) -> bool:
        return self._estop

    @property
    def fault(self) -> str | None:
        with self._lock:
            self._finish_if_done()
            return self._fault

    # ------------------------------------------------------------------ simulation
    def inject_fault(self, message: str = "drive fault") -> None:
        """Simulate a hardware failure: motion stops, moves are refused until :meth:`reset`."""
        with self._lock:
            self._halt()
            self._fault = message

    def panel_stop(self) -> None:
        """The machine's own stop button: the axes stop where they are (an unfinished homing
        leaves the robot not homed), and the panel's input stays set until the PLC reads it
        (:meth:`take_panel_stop`). Not a fault: new moves are allowed."""
        with self._lock:
            self._halt()
            self._panel_stop = True

    def take_panel_stop(self) -> bool:
        """Whether the panel's stop was pressed since the last call (the PLC's input, read once)."""
        with self._lock:
            pressed, self._panel_stop = self._panel_stop, False
            return pressed

    def break_switch(self, joint: int | str) -> None:
        """Simulate a homing switch that never trips: homing then ends in a fault."""
        i = JOINT_NAMES.index(joint) if isinstance(joint, str) else int(joint)
        if not 0 <= i < 8:
            raise ConfigError(f"joint {joint!r} is not one of the eight joints")
        self._dead_switches.add(i)

    def repair_switches(self) -> None:
        """Undo :meth:`break_switch`: every homing switch trips again."""
        self._dead_switches.clear()

    # ------------------------------------------------------------------ the drives (a controller's view)
    def drive_to(self, target: np.ndarray, duration_s: float) -> np.ndarray:
        """Drive the joints from where they are to ``target`` in ``duration_s``: the axes' drives.

        What a motion controller (an NC) makes the drives do: a straight line in joint space,
        every axis arriving together, stopping at the encoder counts :meth:`_quantize_inside`
        gives. None of the robot's rules is checked here (joint limits, the needle interlock,
        homing: they are the controller's); only the mechanism's own: a stage cannot pass its
        true singular Δ.

        Parameters
        ----------
        target : array_like, shape (8,), rad|mm
        duration_s : float
            Simulated seconds.

        Returns
        -------
        numpy.ndarray, shape (8,)
            The encoder positions the drives stop at.

        Raises
        ------
        HardwareFault
            A non-finite target, or a stage that would jam.
        """
        with self._lock:
            target = np.asarray(target, float).reshape(8)
            if not np.all(np.isfinite(target)):
                raise HardwareFault(f"drive target {target.tolist()} is not finite")
            self._halt()
            goal = self._quantize_inside(target)
            self._check_true_mechanism(goal)
            self._moves.append(_Move(self._q.copy(), goal, self.time_s, max(0.0, float(duration_s))))
            return goal

    def switch_trips(self, joint: int) -> bool:
        """Whether the homing switch of ``joint`` (0..7) trips (:meth:`break_switch` breaks one)."""
        return int(joint) not in self._dead_switches

    def switch_found(self, joints) -> None:
        """A drive-level homing found the switches of ``joints`` (0..7) at their present position.

        Draws their trip phase (the truth this homing leaves, as :meth:`home`); once all eight
        have been found since :meth:`reset` the robot is :attr:`homed`.
        """
        with self._lock:
            joints = [int(j) for j in joints]
            self._draw_homing_phase(joints)
            self._found.update(joints)
            if len(self._found) == 8 and not self._homed:
                self._homed = True
                self._approach = np.ones(4)  # discs arrive at their switches turning forwards

    def forget_home(self, joint: int) -> None:
        """The controller forgot the home of ``joint`` (0..7): the robot is not homed."""
        with self._lock:
            self._found.discard(int(joint))
            self._homed = False

    def _check_fault(self) -> None:
        if self._fault is not None:
            raise HardwareFault(f"hardware fault: {self._fault}; reset() and home() first")

    def advance(self, dt_s: float) -> None:
        """Let simulated time pass on the manual clock (a move in progress continues)."""
        with self._lock:
            self.clock.advance(dt_s)
            self._finish_if_done()

    def next_change_s(self) -> float | None:
        """Simulated time at which the present motion segment ends (None when still).

        Homing runs in segments (the needle, then the rest, each to its switches and
        then home); a simulation that steps its clock to these times sees every
        segment's end pose.
        """
        with self._lock:
            self._finish_if_done()
            return None if not self._moves else self._moves[0].t0 + self._moves[0].duration

    def _duration(self, start: np.ndarray, goal: np.ndarray) -> float:
        return float(np.max(np.abs(goal - start) / np.asarray(self.drive.velocity_limits)))

    def _finish_if_done(self) -> None:
        now = self.time_s
        while self._moves and now >= self._moves[0].t0 + self._moves[0].duration - 1e-12:
            m = self._moves.pop(0)
            moved = np.abs(m.target - m.start) > 0
            for k, i in enumerate(_DISCS):
                if moved[i]:
                    self._approach[k] = np.sign(m.target[i] - m.start[i])
            for name, idx in STAGE_JOINTS.items():
                if moved[idx].any():
                    sigma = self.scenario.stage(name).repeatability_mm
                    self._repeat[name] = self.rng.normal(0.0, sigma, 2) if sigma > 0 else np.zeros(2)
            self._q = m.target.copy()
            if m.on_end == "homed":
                self._homed = True
                self._approach = np.ones(4)  # discs arrive at their switches turning forwards
            elif m.on_end is not None:
                self._fault = m.on_end
                self._moves = []

    def _check_true_mechanism(self, q: np.ndarray) -> None:
        """A real stage cannot pass its (true) singular Δ: the scissor would jam. Refuse.

        Under a load (``StageEffects.load``) the drives twist on top of the command: the twisted
        pose must stay short of the singular Δ as well (near it the twist grows without bound).
        """
        for name, idx in STAGE_JOINTS.items():
            errors, geometry = self._true.stage(name), self.geometry.stage(name)
            qs = np.asarray(q, float)[idx]
            load = self.scenario.stage(name).load
            with np.errstate(invalid="ignore"):
                twisted = qs if load is None else qs + load.twist(qs, geometry, errors)
            margins = [float(singularity_margin_rad(v, geometry, errors)) for v in (qs, twisted)]
            if not all(math.isfinite(m) and m >= 0 for m in margins):
                delta = qs[1] - qs[0] + errors.dtheta2 - errors.dtheta1
                singular = delta + margins[0]
                what = (f"Δ = {math.degrees(delta):.2f}° is beyond" if margins[0] < 0 else
                        f"Δ = {math.degrees(delta):.2f}° and the drives' twist under the load pass")
                raise HardwareFault(
                    f"{name} stage would jam: {what} this mechanism's singular Δ = {math.degrees(singular):.2f}° "
                    "(its true lengths); move refused")

    def _quantize(self, q: np.ndarray) -> np.ndarray:
        res = self.drive.resolution()
        return np.round(np.asarray(q, float) / res) * res

    def _quantize_inside(self, q: np.ndarray) -> np.ndarray:
        """The encoder counts the drive stops at for a command ``q`` inside the limits.

        The nearest count, unless that lies beyond a limit the command kept: then one
        count inwards (for a Δ, the second disc's), so a valid command ends valid.
        """
        q = np.asarray(q, float)
        res = self.drive.resolution()
        counts = np.round(q / res)
        limits = joint_limits(self.geometry)
        for i, name in ((0, "probe_rotation_rad"), (1, "probe_translation_mm"),
                        (6, "needle_rotation_rad"), (7, "needle_insertion_mm")):
            lo, hi = limits[name]
            if lo - 1e-12 <= q[i] <= hi + 1e-12:
                counts[i] += int(counts[i] * res[i] < lo) - int(counts[i] * res[i] > hi)
        for name, (i1, i2) in STAGE_JOINTS.items():
            lo, hi = limits[f"delta_{name}_rad"]
            if lo - 1e-12 <= q[i2] - q[i1] <= hi + 1e-12:
                delta = counts[i2] * res[i2] - counts[i1] * res[i1]
                counts[i2] += int(delta < lo) - int(delta > hi)
        return counts * res

    # ------------------------------------------------------------------ the truth
    @property
    def true_calibration(self) -> Calibration:
        """The truth as this homing left it: δθ plus the homing's sub-count phase."""
        return self._true

    def true_stage_point(self, stage: str) -> np.ndarray:
        """Where the stage end really is, in its stage frame, mm (2,)."""
        errors = self._true.stage(stage)
        effects = self.scenario.stage(stage)
        idx = STAGE_JOINTS[stage]
        geometry = self.geometry.stage(stage)
        qs = self.read_joints()[idx] + effects.lag_rad(self._approach[[_DISCS.index(i) for i in idx]])
        if effects.load is not None:  # the drives twist under the load (scenarios.LoadLaw)
            qs = qs + effects.load.twist(qs, geometry, errors)
        p = stage_fk(qs, geometry, errors)
        phys = qs + [errors.dtheta1, errors.dtheta2]
        if effects.load is not None:
            p = p + effects.load.hinge_offset(phys, geometry, errors)
        return p + effects.sag_offset(phys, geometry, errors) + self._repeat[stage]

    def true_end_points(self) -> tuple[np.ndarray, np.ndarray]:
        """True T1 and T2 in the base frame, mm (3,) each."""
        a = self.truth.assembly
        p1, p2 = self.true_stage_point("top"), self.true_stage_point("bottom")
        sag = self.scenario.assembled_offset  # the assembled robot's own sag (Scenario.assembled_sag_mm)
        t1 = np.append(p1, self.geometry.z_t_mm) + a.top_offset() + sag(p1, self.geometry.top)
        t2 = np.append(p2, self.geometry.z_b_mm) + a.bottom_offset() + sag(p2, self.geometry.bottom)
        return t1, t2

    def true_needle_tip(self) -> np.ndarray:
        """Where the needle tip really is: the true guide line and the true needle driver, mm (3,)."""
        t1, t2 = self.true_end_points()
        q = self.read_joints()
        return needle_tip(t1, t2, q[7], q[6], self._true.needle)

    def true_probe_point(self, points_probe_mm: np.ndarray) -> np.ndarray:
        """Where points fixed in the probe frame {P} really are (true probe errors), mm (..., 3)."""
        q = self.read_joints()
        return probe_point(points_probe_mm, q[0], q[1], self.geometry.probe, self._true.probe)

    # ------------------------------------------------------------------ measurements
    def measure_stage(self, stage: str) -> np.ndarray:
        """Tracker reading of the stage end in the stage frame, mm (2,)."""
        p = np.append(self.true_stage_point(stage), 0.0)
        return self.tracker.measure_in_base(p)[:2]

    def measure_probe(self, marker_probe_mm: np.ndarray) -> np.ndarray:
        """Tracker reading of a marker mounted on the probe at ``marker_probe_mm`` in {P}, mm (3,)."""
        return self.tracker.measure_in_base(self.true_probe_point(np.asarray(marker_probe_mm, float)))

    def measure_needle_tip(self) -> np.ndarray:
        """Tracker reading of the needle tip (base frame), mm (3,)."""
        return self.tracker.measure_in_base(self.true_needle_tip())

    def measure_needle(self, distance_mm: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Tracker readings of T2 and of the guide-line point ``distance_mm`` beyond it (base frame).

        The assembly protocol's point (eq. 2): a marker on the guide line T1→T2, which the
        needle driver's own errors do not move (for the tip, :meth:`measure_needle_tip`).
        """
        distance = self.geometry.needle.tip_distance_mm if distance_mm is None else distance_mm
        t1, t2 = self.true_end_points()
        tip = t2 + needle_axis(t1, t2) * distance
        m = self.tracker.measure_in_base(np.stack([t2, tip]))
        return m[0], m[1]
