"""Joint trajectories to animate, sampled from a robot that runs in simulated time.

The digital twin (:class:`~trusbot.twin.robot.VirtualRobot`) moves in simulated time:
a move commanded with ``wait=False`` progresses as :meth:`advance` lets time pass,
and :meth:`read_joints` reports the (encoder-quantised) joints on the way. Sampling
it while advancing gives the frames of an animation that are the twin's own motion,
in the safe order of :func:`~trusbot.safety.insertion_steps`.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Protocol

import numpy as np

from ..errors import TrusbotError
from ..params import JOINT_NAMES
from ..safety import insert_holding, insertion_steps

__all__ = ["SimulatedRobot", "Motion", "record_insertion", "motion_from_log", "MOTION_SCHEMA",
           "JointRecorder"]

log = logging.getLogger(__name__)

#: Schema tag of a joint log (``serve --record`` writes it, ``view`` plays it back).
MOTION_SCHEMA = "trusbot/joint-log-1"


class SimulatedRobot(Protocol):
    """What :func:`record_insertion` needs: a driver whose time is advanced by the caller."""

    def move_joints(self, target: np.ndarray, *, wait: bool = True) -> float: ...
    def read_joints(self) -> np.ndarray: ...
    def advance(self, dt_s: float) -> None: ...


@dataclass(frozen=True)
class Motion:
    """A sampled joint trajectory.

    Attributes
    ----------
    time_s : ndarray, shape (M,)
        Simulated time of each frame from the first, s.
    joints : ndarray, shape (M, 8)
        Joints read back at each frame, :data:`~trusbot.params.JOINT_NAMES` order.
    step : tuple of str, length M
        Which move each frame belongs to (``"start"``, ``"retract"``, ``"align"``, ``"insert"``).
    """

    time_s: np.ndarray
    joints: np.ndarray
    step: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.time_s)

    def to_dict(self) -> dict:
        """JSON-ready joint log (:data:`MOTION_SCHEMA`)."""
        return {"schema": MOTION_SCHEMA, "joint_names": list(JOINT_NAMES),
                "time_s": self.time_s.tolist(), "step": list(self.step),
                "joints": self.joints.tolist()}


def _frames_for(duration_s: float, per_second: float, cap: int) -> int:
    return int(min(cap, max(2, math.ceil(duration_s * per_second))))


def record_insertion(robot: SimulatedRobot, target: np.ndarray, *, max_frames: int = 60,
                     frames_per_second: float = 4.0) -> Motion:
    """Run the insertion sequence on a simulated robot and sample its joints.

    The moves are those of :func:`~trusbot.safety.insertion_steps` (retract, align
    probe and positioner, insert holding the aligned joints), each commanded with
    ``wait=False`` and sampled at evenly spaced simulated times until it ends.

    Parameters
    ----------
    robot : SimulatedRobot
        Homed; it ends at ``target`` (its interlocks refuse an unsafe move).
    target : array_like, shape (8,)
        The planned joints.
    max_frames : int
        Upper bound on the number of frames (≥ 7): a move gets
        ``ceil(duration · frames_per_second)`` frames but at most its share.
    frames_per_second : float
        Frames per simulated second before the cap applies.

    Returns
    -------
    Motion
        First frame: the joints before the sequence; last: after the insert.
    """
    if max_frames < 7:
        raise TrusbotError(f"max_frames = {max_frames}: an insertion needs at least 7 frames")
    times, joints, steps = [0.0], [robot.read_joints()], ["start"]
    t = 0.0
    plan = insertion_steps(robot.read_joints(), target)
    cap = (max_frames - 1) // len(plan)
    for name, q in plan:
        if name == "insert":
            q = insert_holding(robot.read_joints(), q)
        duration = float(robot.move_joints(q, wait=False))
        if duration <= 0.0:
            continue
        n = _frames_for(duration, frames_per_second, cap)
        dt = duration / n
        for _ in range(n):
            robot.advance(dt)
            t += dt
            times.append(t)
            joints.append(robot.read_joints())
            steps.append(name)
    return Motion(np.array(times), np.array(joints), tuple(steps))


def motion_from_log(doc: dict, source: str = "<joint log>") -> Motion:
    """A :class:`Motion` from a joint log (:meth:`Motion.to_dict`); refuses a malformed one.

    Raises
    ------
    TrusbotError
        Wrong schema, joint names in another order, ragged or non-finite rows.
    """
    if not isinstance(doc, dict) or doc.get("schema") != MOTION_SCHEMA:
        raise TrusbotError(f"{source}: not a joint log (expected schema '{MOTION_SCHEMA}')")
    if doc.get("joint_names") != list(JOINT_NAMES):
        raise TrusbotError(f"{source}: joint_names must be {', '.join(JOINT_NAMES)} in that order")
    try:
        q = np.asarray(doc["joints"], dtype=float)
        t = np.asarray(doc["time_s"], dtype=float)
    except (KeyError, TypeError, ValueError) as exc:
        raise TrusbotError(f"{source}: 'joints' and 'time_s' must be numbers ({exc})") from None
    if q.ndim != 2 or q.shape[1] != 8 or len(q) == 0:
        raise TrusbotError(f"{source}: 'joints' must be rows of 8 values, got shape {q.shape}")
    if t.shape != (len(q),) or not (np.isfinite(q).all() and np.isfinite(t).all()):
        raise TrusbotError(f"{source}: 'time_s' must give one finite time per row, and joints be finite")
    step = doc.get("step", [""] * len(q))
    if not isinstance(step, list) or len(step) != len(q):
        raise TrusbotError(f"{source}: 'step' must name one step per row")
    return Motion(t - t[0], q, tuple(str(s) for s in step))


def _step_label(current: np.ndarray, target: np.ndarray) -> str:
    """Name a move as the insertion sequence does: needle-only moves insert or retract."""
    moved = np.abs(np.asarray(target, float) - np.asarray(current, float)) > 1e-12
    if not moved.any():
        return "hold"
    if not moved[:6].any():
        return "insert" if target[7] > current[7] else "retract"
    return "align"


class JointRecorder:
    """A robot driver that records its joints as it is used (``serve --record``).

    Every call passes through to the wrapped driver. Whenever the driver is polled
    (:meth:`is_moving`, :meth:`read_joints`) or commanded (:meth:`move_joints`,
    :meth:`home`, :meth:`stop`), the joints are sampled if at least
    ``min_interval_s`` has passed since the last sample, a move was just
    commanded, or a move was just seen to end; each sample is labelled by the move in progress (``align``,
    ``insert``, ``retract``, ``home``). :meth:`motion` gives the log for
    :func:`motion_from_log` and ``trusbot view --log``.

    Parameters
    ----------
    driver : RobotDriver
    min_interval_s : float
        Shortest time between two samples (by ``clock``), s.
    max_samples : int
        Recording stops (with one warning) after this many samples, so that a long
        session cannot grow the log without bound.
    clock : callable
        Seconds, monotonic (default :func:`time.monotonic`; the twin's simulated
        ``time_s`` for a twin in simulated time).
    """

    def __init__(self, driver: Any, *, min_interval_s: float = 0.1, max_samples: int = 20000,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._driver = driver
        self._min_interval = float(min_interval_s)
        self._max = int(max_samples)
        self._clock = clock
        self._lock = threading.Lock()
        self._times: list[float] = []
        self._joints: list[np.ndarray] = []
        self._steps: list[str] = []
        self._step = "start"
        self._moving = False
        self._warned = False

    def __getattr__(self, name: str) -> Any:  # geometry, homed, fault, advance, ...
        return getattr(self._driver, name)

    @property
    def driver(self) -> Any:
        """The wrapped driver."""
        return self._driver

    def _sample(self, force: bool = False) -> None:
        if not self._driver.homed:
            return
        now = self._clock()
        with self._lock:
            if self._times and not force and now - self._times[-1] < self._min_interval:
                return
            if len(self._times) >= self._max:
                if not self._warned:
                    self._warned = True
                    log.warning("joint log full (%d samples): recording stopped", self._max)
                return
            self._times.append(float(now))
            self._joints.append(np.asarray(self._driver.read_joints(), float).reshape(8).copy())
            self._steps.append(self._step)

    def read_joints(self) -> np.ndarray:
        self._sample()
        return self._driver.read_joints()

    def is_moving(self) -> bool:
        moving = self._driver.is_moving()
        self._sample(force=self._moving and not moving)  # always the pose where a move ended
        self._moving = moving
        return moving

    def move_joints(self, target: np.ndarray, *, wait: bool = True) -> float:
        self._sample(force=True)
        label = _step_label(self._driver.read_joints(), np.asarray(target, float).reshape(8))
        duration = self._driver.move_joints(target, wait=wait)
        self._step = label
        self._moving = not wait
        if wait:
            self._sample(force=True)
        return duration

    def home(self, *args: Any, **kwargs: Any) -> Any:
        self._step = "home"
        result = self._driver.home(*args, **kwargs)
        self._sample(force=True)
        return result

    def stop(self) -> None:
        self._driver.stop()
        self._sample(force=True)

    def motion(self) -> Motion:
        """The samples so far (time from the first sample)."""
        with self._lock:
            if not self._times:
                return Motion(np.zeros(0), np.zeros((0, 8)), ())
            t = np.array(self._times)
            return Motion(t - t[0], np.array(self._joints), tuple(self._steps))
