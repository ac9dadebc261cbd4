"""Calibration data collection on a robot: drive a protocol, record tracker measurements.

:func:`collect_stage` and :func:`collect_assembly` run a protocol on any
:class:`~trusbot.drivers.robot_driver.RobotDriver` measured by any :class:`~trusbot.trackers.Tracker`,
and write the CSV that ``calibrate`` (and ``verify``) read. Per pose: move (with the
protocol's unidirectional approach), settle, take N tracker samples, average them;
a pose whose reading is missing (tool out of view) or whose samples scatter beyond
a threshold is sampled again, up to a number of retries.

The file is valid at every moment: the tag line (``# trusbot: kind=stage stage=top
protocol=radial``, see :func:`~trusbot.io.measurements.measurement_tags`) and the header are
written first, then each row is written whole, flushed and fsynced as it is taken. Every row names its ``pose``
(index in the protocol), the ``stage`` and the ``protocol``, so that an interrupted
collection (Ctrl-C, a fault, a killed process) is continued with ``resume=True``
from the next pose, none lost or repeated, and data of another stage or protocol
is refused.
"""

from __future__ import annotations

import hashlib
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .drivers.robot_driver import RobotDriver
from .errors import ConfigError, DataFileError, TrackerError, TrusbotError
from .io.atomic import write_text_atomic
from .io.measurements import ASSEMBLY_COLUMNS, STAGE_COLUMNS, measurement_tags
from .io.table import format_table, read_table
from .params import STAGE_JOINTS, STAGE_NAMES, Calibration, StageGeometry
from .progress import Progress
from .protocol_run import make_ready, visit_assembly_poses, visit_stage_poses
from .trackers import Tracker
from .protocols import (AssemblyProtocol, StageProtocol, assembly_protocol, read_stage_protocol,
                             single_stage_protocol, verification_protocol)

__all__ = ["CollectOptions", "CollectResult", "collect_stage", "collect_assembly", "stage_protocol_named",
           "assembly_protocol_named", "CollectError"]

#: Columns every collected file has after the measurement columns.
TAG_COLUMNS = ("pose", "stage", "protocol", "samples", "scatter_mm")


class CollectError(TrackerError):
    """A pose could not be measured after its retries; the file holds every pose before it."""


@dataclass(frozen=True)
class CollectOptions:
    """How each pose is measured.

    Attributes
    ----------
    settle_s : float
        Wait after a move before sampling, s (the robot's own time: the twin's clock).
    samples : int
        Tracker readings averaged per pose.
    max_scatter_mm : float
        A pose is sampled again when a reading lies farther than this from the mean, mm.
    retries : int
        How often a pose is sampled again before the collection stops.
    sample_timeout_s : float
        How long the tracker may take to deliver the samples (wall clock), s.
    """

    settle_s: float = 0.5
    samples: int = 10
    max_scatter_mm: float = 0.1
    retries: int = 3
    sample_timeout_s: float = 2.0

    def __post_init__(self) -> None:
        if not (self.settle_s >= 0 and np.isfinite(self.settle_s)):
            raise ConfigError(f"settle time {self.settle_s} s must be >= 0")
        if self.samples < 1:
            raise ConfigError(f"samples = {self.samples} must be >= 1")
        if not self.max_scatter_mm > 0:
            raise ConfigError(f"max scatter {self.max_scatter_mm} mm must be > 0")
        if self.retries < 0:
            raise ConfigError(f"retries = {self.retries} must be >= 0")
        if not self.sample_timeout_s > 0:
            raise ConfigError(f"sample timeout {self.sample_timeout_s} s must be > 0")


@dataclass(frozen=True)
class CollectResult:
    """What a collection did.

    Attributes
    ----------
    path : str
    total : int
        Poses in the protocol.
    done_before : int
        Poses the file held when the run started (resume).
    taken : int
        Poses measured by this run.
    rejected : int
        Samplings rejected (missing reading or scatter) and taken again.
    seconds : float
        Wall-clock time of this run.
    """

    path: str
    total: int
    done_before: int
    taken: int
    rejected: int
    seconds: float

    @property
    def complete(self) -> bool:
        return self.done_before + self.taken == self.total

    @property
    def seconds_per_pose(self) -> float:
        return self.seconds / self.taken if self.taken else float("nan")


# ---------------------------------------------------------------------------- protocols by name
def _file_tag(path: str) -> str:
    from .io.reading import MAX_CSV_BYTES, read_bytes
    p = Path(path)
    digest = hashlib.sha256(read_bytes(p, max_bytes=MAX_CSV_BYTES, what="protocol file")).hexdigest()[:12]
    return f"{p.name}#{digest}"


def stage_protocol_named(name: str, geometry: StageGeometry = StageGeometry()) -> tuple[StageProtocol, str]:
    """``radial`` (the paper's 288 poses, kept within ``geometry``'s reach) or a pose file;
    returns (protocol, its tag for the file)."""
    if name == "radial":
        return single_stage_protocol(geometry=geometry), "radial"
    if name in ("pairs", "verification"):
        raise ConfigError(f"protocol {name!r} is an assembly protocol: use it with 'collect assembly'")
    return read_stage_protocol(name), _file_tag(name)


def assembly_protocol_named(name: str) -> tuple[AssemblyProtocol, str]:
    """``pairs`` (the paper's 141) or ``verification`` (100); returns (protocol, its tag)."""
    if name == "pairs":
        return assembly_protocol(), "pairs"
    if name == "verification":
        return verification_protocol(), "verification"
    raise ConfigError(f"assembly protocol {name!r}: expected 'pairs' or 'verification' "
                      "(a pose file is a stage protocol: 'collect stage')")


# ---------------------------------------------------------------------------- the file
class _RowFile:
    """A CSV whose rows are appended whole and made durable one by one."""

    def __init__(self, path: Path, header: tuple[str, ...], *, stage: str, protocol: str,
                 resume: bool) -> None:
        self.path = path
        self.header = header
        kind = "assembly" if stage == "assembly" else "stage"
        self.tags = measurement_tags(kind, stage=None if kind == "assembly" else stage, protocol=protocol)
        self.done = 0
        if path.exists():
            if not resume:
                raise ConfigError(f"{path} exists: --resume continues it, or choose another --out")
            self.done = self._check_existing(stage, protocol)
        else:
            if resume and path.parent and not path.parent.exists():
                raise ConfigError(f"cannot resume {path}: its folder does not exist")
            self._create()
        self._fd = os.open(path, os.O_WRONLY | os.O_APPEND)

    def _create(self) -> None:
        # the tag line and header appear whole, through a temporary file of an unpredictable name
        # that is never a planted link (io.atomic): no input is overwritten
        write_text_atomic(self.path, format_table({h: [] for h in self.header}, self.tags))

    def _check_existing(self, stage: str, protocol: str) -> int:
        from .io.reading import MAX_CSV_BYTES, read_bytes
        raw = read_bytes(self.path, max_bytes=MAX_CSV_BYTES, what="collection file")
        if raw and not raw.endswith(b"\n"):  # a row torn by a crash: drop it, it is taken again
            cut = raw.rfind(b"\n") + 1
            with open(self.path, "r+b") as f:
                f.truncate(cut)
                f.flush()
                os.fsync(f.fileno())
        required = [h for h in self.header if h not in ("stage", "protocol")]
        table = read_table(self.path, required, min_rows=0, what="collected poses")
        if table.tags and table.tags != self.tags:
            line = " ".join(f"{k}={v}" for k, v in table.tags.items())
            want = " ".join(f"{k}={v}" for k, v in self.tags.items())
            raise DataFileError(self.path, f"cannot resume: its tag line says {line}, this run collects {want}",
                                line=1)
        if table.header[:len(self.header)] != self.header:
            raise DataFileError(self.path, f"cannot resume: the header is {','.join(table.header)}, "
                                f"a {stage} collection writes {','.join(self.header)}", line=1)
        for column, expected in (("stage", stage), ("protocol", protocol)):
            other = sorted(set(table.text[column]) - {expected})
            if other:
                raise DataFileError(self.path, f"cannot resume: it holds {column} {other[0]!r}, this run "
                                    f"collects {column} {expected!r}", column=column)
        poses = table.numbers["pose"]
        if not np.array_equal(poses, np.arange(len(poses))):
            raise DataFileError(self.path, "cannot resume: its poses are not 0, 1, 2, ... in order",
                                column="pose")
        return len(poses)

    def append(self, row: dict) -> None:
        line = format_table({h: [row[h]] for h in self.header}).split("\n", 1)[1]
        os.write(self._fd, line.encode("utf-8"))  # one write of the whole row
        os.fsync(self._fd)
        self.done += 1

    def close(self) -> None:
        os.close(self._fd)


# ---------------------------------------------------------------------------- measuring
def _settle(robot: RobotDriver, seconds: float) -> None:
    """Let the robot stand ``seconds`` of its own time (the twin's clock, or the wall clock)."""
    clock = getattr(robot, "clock", None)
    if clock is not None and getattr(clock, "manual", False):
        clock.sleep(seconds)
    elif seconds > 0:
        time.sleep(seconds)


def _ready(robot: RobotDriver, *, reset: bool, resume: bool) -> np.ndarray:
    """A homed robot with the needle retracted (:func:`~trusbot.protocol_run.make_ready`): faults
    are cleared only when asked, and a resumed collection does not home a robot by itself (it
    stopped in a fault, or someone reset it: the operator re-homes it with --reset)."""
    return make_ready(robot, reset=reset, may_home=not resume,
                      how="run again with --reset (resets and homes)")


def _record(f: _RowFile, row: dict, labels: dict[str, list[str]], i: int, n: int,
            progress: Progress | None) -> None:
    """Write pose ``i``'s row with its protocol labels, then tell ``progress``."""
    row.update({k: v[i] for k, v in labels.items()})
    f.append(row)
    if progress:
        progress(i + 1, n)


def _stop_on_error(robot: RobotDriver) -> None:
    """A collection that ends in an error leaves nothing moving (the driver has stopped a fault)."""
    try:
        robot.stop()
    except TrusbotError:
        pass


def _measure(robot: RobotDriver, tracker: Tracker, tools: tuple[str, ...], options: CollectOptions,
             where: str) -> tuple[dict[str, np.ndarray], float, int]:
    """Averaged readings per tool at the present pose, their largest scatter, rejections."""
    rejected, reason = 0, ""
    for _ in range(options.retries + 1):
        _settle(robot, options.settle_s)
        try:
            samples = {t: tracker.sample(t, options.samples, timeout_s=options.sample_timeout_s)
                       for t in tools}
        except TrackerError as exc:
            rejected, reason = rejected + 1, str(exc)
            continue
        means = {t: s.mean(axis=0) for t, s in samples.items()}
        scatter = max(float(np.max(np.linalg.norm(s - means[t], axis=1))) for t, s in samples.items())
        if scatter <= options.max_scatter_mm:
            return means, scatter, rejected
        rejected += 1
        reason = (f"samples scatter {scatter:.4f} mm from their mean, more than the "
                  f"{options.max_scatter_mm:g} mm allowed")
    raise CollectError(f"{where}: no usable tracker reading after {options.retries + 1} tries "
                       f"(last: {reason}); the file holds every pose before it, --resume continues")


def collect_stage(robot: RobotDriver, tracker: Tracker, stage: str, protocol: StageProtocol, out,
                  *, protocol_tag: str, command_model: Calibration | None = None, resume: bool = False,
                  reset: bool = False, options: CollectOptions = CollectOptions(),
                  progress: Progress | None = None) -> CollectResult:
    """Run a single-stage protocol and record ``theta1_rad,theta2_rad,x_mm,y_mm`` per pose.

    Targets become joints as in the twin's experiment (the ρ < 0 IK of ``command_model``,
    nominal by default) unless the protocol gives joints; the recorded joints are the
    encoders' after the move, the point the average of the tracker's ``stage`` tool
    readings in the stage frame (its z dropped). ``progress(done, total)`` after each pose,
    ``done`` counting a resumed file's poses (:mod:`trusbot.progress`).
    """
    if stage not in STAGE_NAMES:
        raise ConfigError(f"stage {stage!r}: one of {', '.join(STAGE_NAMES)}")
    idx = STAGE_JOINTS[stage]
    commanded = protocol.commanded_joints(robot.geometry.stage(stage),
                                          (command_model or Calibration()).stage(stage),
                                          stage_name=f"{stage} stage")
    _check_commandable(commanded, robot.geometry.stage(stage), (command_model or Calibration()).stage(stage))
    labels = {k: [str(int(v)) for v in vals] for k, vals in protocol.labels.items() if k != "pose"}
    header = (*STAGE_COLUMNS, *TAG_COLUMNS, *labels)
    start = time.monotonic()
    f = _RowFile(Path(out), header, stage=stage, protocol=protocol_tag, resume=resume)
    before, rejected, n = f.done, 0, len(protocol)
    try:
        if before < n:
            q = _ready(robot, reset=reset, resume=resume and before > 0)
            for i in visit_stage_poses(robot, stage, commanded, q, approach_rad=protocol.approach_rad,
                                       start=before):
                means, scatter, r = _measure(robot, tracker, (stage,), options, f"{stage} pose {i}")
                rejected += r
                joints = robot.read_joints()[idx]
                row = {"theta1_rad": float(joints[0]), "theta2_rad": float(joints[1]),
                       "x_mm": float(means[stage][0]), "y_mm": float(means[stage][1]), "pose": i,
                       "stage": stage, "protocol": protocol_tag, "samples": options.samples,
                       "scatter_mm": round(scatter, 6)}
                _record(f, row, labels, i, n, progress)
    except TrusbotError:
        _stop_on_error(robot)
        raise
    finally:
        f.close()
    return CollectResult(str(out), n, before, f.done - before, rejected, time.monotonic() - start)


def _check_commandable(commanded: np.ndarray, geometry, errors) -> None:
    """Refuse a protocol with a pose the stage cannot take before the robot moves or a file is
    made: a planned sequence is never stopped halfway by its own poses."""
    from .kinematics.stage_limits import stage_joint_status
    status = stage_joint_status(commanded, geometry, errors)
    bad = np.flatnonzero(status != "ok")
    if bad.size:
        k = int(bad[0])
        lo, hi = np.degrees(geometry.delta_limits_rad)
        delta = np.degrees(commanded[k, 1] - commanded[k, 0])
        raise ConfigError(f"pose {k + 1} of {len(commanded)} of the protocol cannot be commanded "
                          f"({status[k]}: Δ = θ2 − θ1 = {delta:.3f}°, limits [{lo:.3f}°, {hi:.3f}°]); "
                          f"{bad.size} such poses: nothing was moved or written")


def collect_assembly(robot: RobotDriver, tracker: Tracker, protocol: AssemblyProtocol, out, *,
                     protocol_tag: str, command_model: Calibration | None = None, resume: bool = False,
                     reset: bool = False, options: CollectOptions = CollectOptions(),
                     progress: Progress | None = None) -> CollectResult:
    """Point the needle through each (top, bottom) pair; record T2 (``ins``) and the tip point.

    As :func:`trusbot.twin.run_assembly_protocol`: targets to joints by the ρ < 0 IK of
    ``command_model``; the recorded joints are the encoders', the points the averaged
    ``ins`` and ``tip`` tool readings in the base frame.
    """
    header = (*ASSEMBLY_COLUMNS, *TAG_COLUMNS, *protocol.labels)
    labels = {k: [str(int(v)) for v in vals] for k, vals in protocol.labels.items()}
    start = time.monotonic()
    f = _RowFile(Path(out), header, stage="assembly", protocol=protocol_tag, resume=resume)
    before, rejected, n = f.done, 0, len(protocol)
    try:
        if before < n:
            q = _ready(robot, reset=reset, resume=resume and before > 0)
            for i in visit_assembly_poses(robot, protocol, q, command_model=command_model, start=before):
                means, scatter, r = _measure(robot, tracker, ("ins", "tip"), options, f"assembly pose {i}")
                rejected += r
                q = robot.read_joints()
                row: dict[str, object] = {name: float(q[2 + k]) for k, name in enumerate(ASSEMBLY_COLUMNS[:4])}
                for k, axis in enumerate("xyz"):
                    row[f"ins_{axis}_mm"] = float(means["ins"][k])
                    row[f"tip_{axis}_mm"] = float(means["tip"][k])
                row.update({"pose": i, "stage": "assembly", "protocol": protocol_tag,
                            "samples": options.samples, "scatter_mm": round(scatter, 6)})
                _record(f, row, labels, i, n, progress)
    except TrusbotError:
        _stop_on_error(robot)
        raise
    finally:
        f.close()
    return CollectResult(str(out), n, before, f.done - before, rejected, time.monotonic() - start)
