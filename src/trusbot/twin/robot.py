"""The virtual robot: true parameters, homing, encoders, timed motion, interlocks.

It is commanded in joint values (what a controller sends), moves by its true
model (the truth's errors plus the scenario's unmodeled effects), and is measured
by an :class:`~trusbot.twin.tracker.OpticalTracker`. It implements
:class:`trusbot.driver.RobotDriver`, so a hardware driver can take its place.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError, EmergencyStopError, HardwareFault, InterlockError
from ..kinematics.assembly import needle_axis
from ..kinematics.stage import singularity_margin_rad, stage_fk
from ..params import STAGE_JOINTS, Calibration, RobotGeometry
from ..safety import check_move
from .scenarios import Scenario, get_scenario
from .tracker import OpticalTracker

__all__ = ["DriveConfig", "VirtualRobot", "HardwareFault"]

_DISCS = (*STAGE_JOINTS["top"], *STAGE_JOINTS["bottom"])  # θt1, θt2, θb1, θb2 in the joint vector


@dataclass(frozen=True)
class DriveConfig:
    """Encoders, velocity limits and homing of the eight joints.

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
    switch_rad : tuple of 4 float
        Nominal angles of the four disc switches (CAD), rad.
    home_offset_rad : tuple of 4 float
        Configured offset from the switch to the home pose, rad.
    """

    counts_per_motor_rev: int = 4096
    gear_ratio: float = 29.0
    belt_ratio: float = 3.0
    linear_mm_per_count: float = 0.001
    velocity_limits: tuple[float, ...] = (0.5, 10.0, 0.8, 0.8, 0.8, 0.8, 3.0, 5.0)
    switch_rad: tuple[float, ...] = (math.radians(60.0), math.radians(100.0),
                                     math.radians(60.0), math.radians(100.0))
    home_offset_rad: tuple[float, ...] = (math.radians(10.0),) * 4

    def __post_init__(self) -> None:
        if len(self.velocity_limits) != 8 or min(self.velocity_limits) <= 0:
            raise ConfigError("velocity_limits needs 8 positive values (rad/s or mm/s)")
        if self.counts_per_motor_rev <= 0 or self.gear_ratio <= 0 or self.belt_ratio <= 0:
            raise ConfigError("encoder counts and ratios must be > 0")

    @property
    def disc_rad_per_count(self) -> float:
        return 2.0 * math.pi / (self.counts_per_motor_rev * self.gear_ratio * self.belt_ratio)

    def resolution(self) -> np.ndarray:
        """Joint value of one encoder count, per joint, shape (8,)."""
        rot = self.disc_rad_per_count
        lin = self.linear_mm_per_count
        return np.array([rot, lin, rot, rot, rot, rot, rot, lin])

    def home_joints(self) -> np.ndarray:
        """The joint values at home, shape (8,): discs at switch + offset, the rest at 0."""
        q = np.zeros(8)
        q[list(_DISCS)] = np.add(self.switch_rad, self.home_offset_rad)
        return q


@dataclass
class _Move:
    start: np.ndarray
    target: np.ndarray
    t0: float
    duration: float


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
    seed : int
        Seeds homing phase, repeatability and (if no tracker is given) tracker noise.
    """

    def __init__(self, geometry: RobotGeometry = RobotGeometry(), truth: Calibration | None = None,
                 scenario: Scenario | str = "ideal", tracker: OpticalTracker | None = None,
                 drive: DriveConfig = DriveConfig(), seed: int = 0) -> None:
        self.geometry = geometry
        self.truth = Calibration.paper_table5() if truth is None else truth
        self.scenario = get_scenario(scenario) if isinstance(scenario, str) else scenario
        self.drive = drive
        self.rng = np.random.default_rng(seed)
        self.tracker = tracker if tracker is not None else OpticalTracker(
            rng=np.random.default_rng([seed, 1]))
        self.time_s = 0.0
        self._homed = False
        self._estop = False
        self._fault: str | None = None
        self._q = drive.home_joints() + self.rng.uniform(-0.3, 0.3, 8) * np.array([1, 0, 1, 1, 1, 1, 0, 0])
        self._move: _Move | None = None
        self._true = self.truth  # refined by homing's sub-count phase (see home())
        self._approach = np.ones(4)
        self._repeat = {"top": np.zeros(2), "bottom": np.zeros(2)}

    # ------------------------------------------------------------------ driver interface
    def home(self) -> None:
        """Turn each disc until its switch trips, then go to switch + offset.

        The true switch lies δθ from its CAD angle (the home-offset error the
        calibration identifies); the trip is seen at the next encoder count, so
        the home is found to within one count.
        """
        if self._estop:
            raise EmergencyStopError("emergency stop is latched: reset() before homing")
        self._check_fault()
        phase = self.rng.uniform(0.0, self.drive.disc_rad_per_count, 4)
        t, b = self.truth.top, self.truth.bottom
        self._true = dataclasses.replace(
            self.truth,
            top=dataclasses.replace(t, dtheta1=t.dtheta1 + phase[0], dtheta2=t.dtheta2 + phase[1]),
            bottom=dataclasses.replace(b, dtheta1=b.dtheta1 + phase[2], dtheta2=b.dtheta2 + phase[3]))
        self._approach = np.ones(4)  # discs arrive at their switches turning forwards
        self._q = self._quantize(self.drive.home_joints())
        self._move = None
        self._homed = True
        self.time_s += 2.0 * math.pi / self.drive.velocity_limits[2]  # at most one turn each

    def move_joints(self, target: np.ndarray, *, wait: bool = True) -> float:
        if self._estop:
            raise EmergencyStopError("emergency stop is latched: reset() and home() before moving")
        self._check_fault()
        if not self._homed:
            raise InterlockError("the robot is not homed: call home() first")
        target = np.asarray(target, float).reshape(8)
        current = self.read_joints()
        check_move(current, target, self.geometry)
        self._finish_if_done()
        if self._move is not None:  # a new command takes over from where the robot is now
            self._q = current
            self._move = None
        goal = self._quantize(target)
        self._check_true_mechanism(goal)
        duration = float(np.max(np.abs(goal - self._q) / np.asarray(self.drive.velocity_limits)))
        self._move = _Move(self._q.copy(), goal, self.time_s, duration)
        if wait:
            self.advance(duration)
        return duration

    def read_joints(self) -> np.ndarray:
        self._finish_if_done()
        if self._move is None:
            return self._q.copy()
        m = self._move
        s = 1.0 if m.duration <= 0 else min(1.0, (self.time_s - m.t0) / m.duration)
        return self._quantize(m.start + s * (m.target - m.start))

    def is_moving(self) -> bool:
        self._finish_if_done()
        return self._move is not None

    def stop(self) -> None:
        q = self.read_joints()
        self._move = None
        self._q = q

    def emergency_stop(self) -> None:
        self.stop()
        self._estop = True

    def reset(self) -> None:
        self._estop = False
        self._fault = None
        self._homed = False

    def close(self) -> None:
        """Nothing to release: the twin lives in this process."""
        self.stop()

    # ------------------------------------------------------------------ simulation
    @property
    def homed(self) -> bool:
        return self._homed

    @property
    def estop_latched(self) -> bool:
        return self._estop

    def inject_fault(self, message: str = "drive fault") -> None:
        """Simulate a hardware failure: motion stops, moves are refused until :meth:`reset`."""
        self.stop()
        self._fault = message

    @property
    def fault(self) -> str | None:
        return self._fault

    def _check_fault(self) -> None:
        if self._fault is not None:
            raise HardwareFault(f"hardware fault: {self._fault}; reset() and home() first")

    def advance(self, dt_s: float) -> None:
        """Let simulated time pass (a move in progress continues)."""
        self.time_s += max(0.0, float(dt_s))
        self._finish_if_done()

    def wait(self, timeout_s: float | None = None) -> None:
        """Advance simulated time to the end of the present move (simulated time cannot time out)."""
        if self._move is not None:
            self.advance(self._move.t0 + self._move.duration - self.time_s)

    def _finish_if_done(self) -> None:
        m = self._move
        if m is None or self.time_s < m.t0 + m.duration - 1e-12:
            return
        self._move = None
        moved = np.abs(m.target - m.start) > 0
        for k, i in enumerate(_DISCS):
            if moved[i]:
                self._approach[k] = np.sign(m.target[i] - m.start[i])
        for name, idx in STAGE_JOINTS.items():
            if moved[idx].any():
                sigma = self.scenario.stage(name).repeatability_mm
                self._repeat[name] = self.rng.normal(0.0, sigma, 2) if sigma > 0 else np.zeros(2)
        self._q = m.target.copy()

    def _check_true_mechanism(self, q: np.ndarray) -> None:
        """A real stage cannot pass its (true) singular Δ: the scissor would jam. Refuse."""
        for name, idx in STAGE_JOINTS.items():
            errors, geometry = self._true.stage(name), self.geometry.stage(name)
            margin = float(singularity_margin_rad(q[idx], geometry, errors))
            if margin < 0:
                delta = q[idx[1]] - q[idx[0]] + errors.dtheta2 - errors.dtheta1
                singular = delta + margin
                raise HardwareFault(
                    f"{name} stage would jam: Δ = {math.degrees(delta):.2f}° is beyond this mechanism's "
                    f"singular Δ = {math.degrees(singular):.2f}° (its true lengths); move refused")

    def _quantize(self, q: np.ndarray) -> np.ndarray:
        res = self.drive.resolution()
        return np.round(np.asarray(q, float) / res) * res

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
        qs = self.read_joints()[idx] + effects.lag_rad(self._approach[[_DISCS.index(i) for i in idx]])
        p = stage_fk(qs, self.geometry.stage(stage), errors)
        phys = qs + [errors.dtheta1, errors.dtheta2]
        return p + effects.sag_offset(phys, self.geometry.stage(stage), errors) + self._repeat[stage]

    def true_end_points(self) -> tuple[np.ndarray, np.ndarray]:
        """True T1 and T2 in the base frame, mm (3,) each."""
        a = self.truth.assembly
        t1 = np.append(self.true_stage_point("top"), self.geometry.z_t_mm) + a.top_offset()
        t2 = np.append(self.true_stage_point("bottom"), self.geometry.z_b_mm) + a.bottom_offset()
        return t1, t2

    def true_needle_tip(self) -> np.ndarray:
        t1, t2 = self.true_end_points()
        return t2 + needle_axis(t1, t2) * self.read_joints()[7]

    # ------------------------------------------------------------------ measurements
    def measure_stage(self, stage: str) -> np.ndarray:
        """Tracker reading of the stage end in the stage frame, mm (2,)."""
        p = np.append(self.true_stage_point(stage), 0.0)
        return self.tracker.measure_in_base(p)[:2]

    def measure_needle(self, distance_mm: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Tracker readings of T2 and of the needle point ``distance_mm`` beyond it (base frame)."""
        distance = self.geometry.needle.tip_distance_mm if distance_mm is None else distance_mm
        t1, t2 = self.true_end_points()
        tip = t2 + needle_axis(t1, t2) * distance
        m = self.tracker.measure_in_base(np.stack([t2, tip]))
        return m[0], m[1]
