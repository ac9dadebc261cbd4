"""The twin's eight drives as TwinCAT NC axes: what the ST program's Tc2_MC2 blocks move.

:class:`TwinNc` keeps, per axis, what TwinCAT's NC keeps (enabled, referenced, its error id,
its job) and makes the twin's drives (:meth:`trusbot.twin.robot.VirtualRobot.drive_to`) do
the jobs. The PLC runtime calls :meth:`TwinNc.update` before each cycle (jobs that ended,
an injected drive fault) and :meth:`TwinNc.commit` after it (the jobs the cycle started).

How the twin's drives differ from an NC (said here, so that nobody reads more into the
simulation): the twin moves its axes together along one straight line in joint space, so the
jobs one cycle starts become one segment that every axis ends at once (the ST program starts
all its axes' moves in one cycle with velocities that make them arrive together, which is the
same motion), an axis whose job is not renewed keeps its target in the new segment, and
``MC_Stop`` stops every axis at once. The NC's parameters here: the reference position of each
axis is the twin's switch (``DriveConfig.switch``), its homing search runs at the axis's
velocity limit, and a search that finds no switch gives up after one turn of travel
(:data:`ERR_HOMING_SWITCH`); while it searches, the other axes searching with it hold (as the
twin's own homing, :meth:`VirtualRobot.home`: a stage's two discs must not part).
"""

from __future__ import annotations

import math
import threading

import numpy as np

from ..errors import ConfigError, HardwareFault, TrusbotError
from ..st.tc2_mc2 import ERR_AXIS_DISABLED, ERR_AXIS_IN_ERROR, AxisSnapshot, NcJob
from ..twin.robot import VirtualRobot

__all__ = ["TwinNc", "NcAxisOfTwin", "ERR_HOMING_SWITCH", "ERR_DRIVE", "ERR_JAM"]

#: The homing search reached the end of its range without its switch.
ERR_HOMING_SWITCH = 0x4A0F
#: The drive reported a fault (the injected ``drive_fault``).
ERR_DRIVE = 0x4650
#: The drives refused a segment that would jam the mechanism (beyond a stage's true singular Δ).
ERR_JAM = 0x4550


class NcAxisOfTwin:
    """One NC axis (the :class:`~trusbot.st.tc2_mc2.NcAxis` protocol) over joint ``index`` of the twin."""

    def __init__(self, nc: TwinNc, index: int) -> None:
        self.nc = nc
        self.index = index
        self.enabled = False
        self.referenced = False
        self.error_id = 0
        self.job: NcJob | None = None  # the motion job (home, move) in the running segment
        self.pending: list[NcJob] = []
        self.stopping = False

    def snapshot(self) -> AxisSnapshot:
        moving = self.job is not None and self.job.state == "busy"
        return AxisSnapshot(position=float(self.nc.positions[self.index]), homed=self.referenced, moving=moving,
                            enabled=self.enabled, error_id=self.error_id,
                            homing=moving and self.job is not None and self.job.kind == "home",
                            stopping=self.stopping)

    def submit(self, job: NcJob) -> None:
        """A stop, a reset or forgetting the reference acts at once (the NC task runs beside the
        PLC's); a motion job waits for :meth:`TwinNc.commit`, which starts one cycle's together."""
        if job.kind == "stop":
            self.nc.halt_axis(self)
            self.stopping = True
            job.end("done")
        elif job.kind == "reset":
            self.error_id = 0
            job.end("done")
        elif job.kind == "forget":
            self.nc.halt_axis(self)
            self.referenced = False
            self.nc.robot.forget_home(self.index)
            job.end("done")
        else:
            self.pending.append(job)

    def set_enable(self, enable: bool) -> None:
        if self.enabled and not enable:  # power off: the axis stops where it is
            self.nc.halt_axis(self)
        self.enabled = enable

    def resolution(self) -> float:
        return float(self.nc.robot.drive.resolution()[self.index])


class TwinNc:
    """The NC of the twin: eight :class:`NcAxisOfTwin` over one :class:`VirtualRobot`.

    Parameters
    ----------
    robot : VirtualRobot
    lock : threading.RLock
        Held by the PLC task around a cycle (fault injection takes it too).
    """

    def __init__(self, robot: VirtualRobot, lock: threading.RLock) -> None:
        self.robot = robot
        self.lock = lock
        self.axes = [NcAxisOfTwin(self, i) for i in range(8)]
        self.positions = robot.read_joints()
        self._segment: list[NcAxisOfTwin] = []  # the axes whose jobs the running segment does
        self._segment_t0 = 0.0
        self._segment_s = 0.0
        self._armed_fault: int | None = None  # axis (0..7) whose drive faults half-way through the next move

    # ------------------------------------------------------------------ fault injection
    def arm_drive_fault(self, axis: int) -> None:
        """The drive of joint ``axis`` (0..7) faults half-way through the next segment that takes time."""
        if not 0 <= axis < 8:
            raise ConfigError(f"axis {axis + 1} is not in 1..8")
        with self.lock:
            self._armed_fault = axis

    @property
    def drive_fault_armed(self) -> bool:
        return self._armed_fault is not None

    def strike_s(self) -> float | None:
        """The twin's time at which the armed drive fault strikes the running segment (None: none)."""
        with self.lock:
            if self._armed_fault is None or not self._segment or self._segment_s <= 0:
                return None
            return self._segment_t0 + 0.5 * self._segment_s

    def disarm(self) -> None:
        with self.lock:
            self._armed_fault = None

    # ------------------------------------------------------------------ the cycle
    def update(self) -> None:
        """Before a PLC cycle: encoder positions, an injected fault, jobs that ended with the segment."""
        robot = self.robot
        moving = robot.is_moving()  # before the encoders: a segment that ended has its final counts
        self.positions = robot.read_joints()
        for a in self.axes:
            a.stopping = False
        if not self._segment:
            return
        if (self._armed_fault is not None and self._segment_s > 0
                and robot.time_s - self._segment_t0 >= 0.5 * self._segment_s - 1e-9):
            axis = self.axes[self._armed_fault]
            self._armed_fault = None
            robot.stop()
            self.positions = robot.read_joints()
            axis.error_id = ERR_DRIVE
            for a in self._segment:
                if a.job is not None:
                    a.job.end("error", ERR_DRIVE) if a is axis else a.job.end("aborted")
            self._segment = []
            return
        if moving:
            return
        found = []
        for a in self._segment:
            job = a.job
            if job is None or job.state != "busy":
                continue
            target = robot.drive.switch[a.index] if job.kind == "home" else job.position
            if abs(self.positions[a.index] - target) > 1.5 * a.resolution() and robot.switch_trips(a.index):
                job.end("aborted")  # stopped short (the panel's stop chain): not there
            elif job.kind == "home":
                if robot.switch_trips(a.index):
                    a.referenced = True
                    found.append(a.index)
                    job.end("done")
                else:
                    a.error_id = ERR_HOMING_SWITCH
                    job.end("error", ERR_HOMING_SWITCH)
            else:
                job.end("done")
        if any(a.error_id == ERR_HOMING_SWITCH for a in self._segment):
            robot.repair_switches()  # an injected broken switch breaks one homing
        if found:
            robot.switch_found(found)
        self._segment = []

    def commit(self) -> None:
        """After a PLC cycle: start the motion jobs it gave, as one segment."""
        motion: list[tuple[NcAxisOfTwin, NcJob]] = []
        for a in self.axes:
            jobs, a.pending = a.pending, []
            for job in jobs:
                if not a.enabled:
                    job.end("error", ERR_AXIS_DISABLED)
                elif a.error_id:
                    job.end("error", ERR_AXIS_IN_ERROR)
                else:
                    motion = [(b, j) for b, j in motion if b is not a]
                    motion.append((a, job))
        if motion:
            self._start(motion)

    def halt_axis(self, axis: NcAxisOfTwin) -> None:
        """Stop ``axis`` (the twin stops every axis: its motion is one segment)."""
        if axis.job is not None and axis.job.state == "busy":
            self.robot.stop()
            self.positions = self.robot.read_joints()
            for a in self._segment:
                if a.job is not None:
                    a.job.end("aborted")
            self._segment = []

    def _start(self, motion: list[tuple[NcAxisOfTwin, NcJob]]) -> None:
        robot = self.robot
        q = robot.read_joints()
        target = q.copy()
        velocity = np.asarray(robot.drive.velocity_limits, float)
        durations = [0.0]
        new = {a.index for a, _ in motion}
        # axes that keep running a job of the present segment keep their targets
        carried = [a for a in self._segment if a.index not in new and a.job is not None and a.job.state == "busy"]
        for a in carried:
            if a.job is not None and a.job.kind == "move":
                target[a.index] = a.job.position
                durations.append(abs(a.job.position - q[a.index]) / max(a.job.velocity, 1e-12))
        searching_dead = []
        for a, job in motion:
            i = a.index
            if job.kind == "home":
                if robot.switch_trips(i):
                    target[i] = robot.drive.switch[i]
                    durations.append(abs(target[i] - q[i]) / velocity[i])
                else:  # the search runs to the far end of its range, then gives up
                    searching_dead.append(i)
                    durations.append(2.0 * math.pi / velocity[i])
            else:
                if not (job.velocity > 0 and math.isfinite(job.velocity) and math.isfinite(job.position)):
                    job.end("error", ERR_JAM if math.isfinite(job.position) else ERR_AXIS_IN_ERROR)
                    continue
                target[i] = job.position
                durations.append(abs(job.position - q[i]) / min(job.velocity, velocity[i]))
        if searching_dead:  # as the twin's own homing: a switch that never trips holds its whole group
            for a, job in motion:
                if job.kind == "home":
                    target[a.index] = q[a.index]
        for a, job in motion:
            if a.job is not None and a.job is not job:
                a.job.end("aborted")
        live = [(a, j) for a, j in motion if j.state == "busy"]
        try:
            robot.drive_to(target, max(durations))
        except HardwareFault:  # the mechanism would jam: the drives refuse, nothing moves (no axis fault)
            for _, job in live:
                job.end("error", ERR_JAM)
            self._segment = []
            return
        except TrusbotError:  # any other refusal of the drives: a drive fault, never a dead PLC task
            for a, job in live:
                a.error_id = ERR_DRIVE
                job.end("error", ERR_DRIVE)
            self._segment = []
            return
        for a, job in live:
            a.job = job
        self._segment = carried + [a for a, _ in live]
        self._segment_t0, self._segment_s = robot.time_s, max(durations)
        self.positions = robot.read_joints()

