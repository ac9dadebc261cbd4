"""The paper's experiments run on a driver and measured by its tracker (§4.1–4.3).

:func:`simulation_twin` builds the twin ``trusbot simulate`` measures with, from ``rng`` (the
CLI's ``--seed``) and the experiment, so that its files can be reproduced from the library.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..io.measurements import AssemblyData, NeedleData, ProbeData, StageData
from ..insertion import retract_needle
from ..params import STAGE_JOINTS, Calibration, RobotGeometry
from ..progress import Progress
from ..protocol_run import make_ready, visit_assembly_poses, visit_stage_poses
from ..protocols import DEFAULT_MARKER_MM, AssemblyProtocol, NeedleProtocol, ProbeProtocol, StageProtocol
from ..randomness import RNGLike, seed_from
from ..safety import insert_holding, needle_inserted, retracted
from .robot import VirtualRobot
from .scenarios import Scenario
from ..trackers.optical import OpticalTracker

__all__ = ["run_stage_protocol", "run_assembly_protocol", "SIMULATIONS", "TwinSeeds", "seeds_for",
           "simulation_twin", "run_probe_protocol", "run_needle_protocol", "MARKER_MOUNTING_SD_MM",
           "true_marker_mm"]

#: The experiments ``trusbot simulate`` runs; each has its own random streams, so that (for one
#: seed) the top and bottom stage files, and the calibration and verification files, are
#: independent draws.
SIMULATIONS = ("stage top", "stage bottom", "assembly calibration", "assembly verification", "fiducials",
               "probe", "needle")

#: How far the twin's tracker marker sits from where it was meant to be mounted on the probe,
#: mm (1 σ per axis, drawn per seed by :func:`true_marker_mm`).
MARKER_MOUNTING_SD_MM = 2.0


@dataclass(frozen=True)
class TwinSeeds:
    """Seeds of one simulated experiment.

    Attributes
    ----------
    robot : int
        Seed of the :class:`VirtualRobot` (its random drive effects).
    tracker : tuple of int
        Seed sequence of the :class:`OpticalTracker`'s noise generator.
    """

    robot: int
    tracker: tuple[int, ...]


def seeds_for(rng: RNGLike, experiment: str) -> TwinSeeds:
    """The seeds ``trusbot simulate --seed SEED`` uses for ``experiment`` (one of :data:`SIMULATIONS`).

    ``rng`` is the seed (or a Generator it is drawn from, :mod:`trusbot.randomness`).

    Examples
    --------
    >>> seeds_for(4, "stage bottom")
    TwinSeeds(robot=7923, tracker=(4, 1, 1))
    """
    if experiment not in SIMULATIONS:
        raise ConfigError(f"unknown experiment '{experiment}': expected one of {', '.join(SIMULATIONS)}")
    k = SIMULATIONS.index(experiment)
    seed = seed_from(rng)
    return TwinSeeds(robot=seed + 7919 * k, tracker=(seed, 1, k))


def simulation_twin(experiment: str, *, rng: RNGLike = 0, geometry: RobotGeometry = RobotGeometry(),
                    truth: Calibration | None = None, scenario: Scenario | str = "paper",
                    sigma_mm: float = 0.015) -> VirtualRobot:
    """The twin ``trusbot simulate`` runs ``experiment`` on (seeds from :func:`seeds_for`).

    Parameters
    ----------
    experiment : str
        One of :data:`SIMULATIONS`.
    rng : int, numpy.random.Generator or None
        The seed (``--seed``), or a Generator to draw it from (:mod:`trusbot.randomness`).
    geometry : RobotGeometry
    truth : Calibration, optional
        The twin's true errors (default: the paper's Table 5).
    scenario : Scenario or str
        Unmodeled effects (default ``"paper"``).
    sigma_mm : float
        Tracker noise per axis, mm.
    """
    seeds = seeds_for(rng, experiment)
    tracker = OpticalTracker(sigma_mm=sigma_mm, rng=np.random.default_rng(list(seeds.tracker)))
    return VirtualRobot(geometry, truth=truth, scenario=scenario, tracker=tracker, rng=seeds.robot)



def run_stage_protocol(robot: VirtualRobot, stage: str, protocol: StageProtocol,
                       command_model: Calibration | None = None,
                       progress: Progress | None = None) -> StageData:
    """Move one stage through ``protocol`` and record encoder joints and tracker readings.

    Targets become joints by the ρ < 0 IK of ``command_model`` (nominal by default),
    unless the protocol gives the joints. ``progress(done, total)`` after each pose
    (:mod:`trusbot.progress`).

    Returns
    -------
    StageData
        Joints as read back from the encoders; the protocol's labels as extra columns.
    """
    q = make_ready(robot)
    idx = STAGE_JOINTS[stage]
    commanded = protocol.commanded_joints(robot.geometry.stage(stage),
                                          (command_model or Calibration()).stage(stage),
                                          stage_name=f"{stage} stage")
    joints = np.empty((len(protocol), 2))
    xy = np.empty((len(protocol), 2))
    for i in visit_stage_poses(robot, stage, commanded, q, approach_rad=protocol.approach_rad):
        joints[i] = robot.read_joints()[idx]
        xy[i] = robot.measure_stage(stage)
        if progress:
            progress(i + 1, len(protocol))
    extra = {k: [str(int(v)) for v in vals] for k, vals in protocol.labels.items()}
    return StageData(joints, xy, extra)


def run_assembly_protocol(robot: VirtualRobot, protocol: AssemblyProtocol,
                          command_model: Calibration | None = None,
                          geometry: RobotGeometry | None = None,
                          progress: Progress | None = None) -> AssemblyData:
    """Point the needle through each (top, bottom) pair and record T2 and the tip point.

    The targets are turned into joints by the ρ < 0 IK of ``command_model`` (nominal
    by default), as the paper's controller did; the recorded joints are the encoders'.
    ``geometry`` is the robot's own by default (``None``: it depends on ``robot``).
    ``progress(done, total)`` after each pose (:mod:`trusbot.progress`).
    """
    q = make_ready(robot)
    n = len(protocol)
    joints, ins, tip = np.empty((n, 4)), np.empty((n, 3)), np.empty((n, 3))
    for i in visit_assembly_poses(robot, protocol, q, geometry=geometry, command_model=command_model):
        joints[i] = robot.read_joints()[2:6]
        ins[i], tip[i] = robot.measure_needle()
        if progress:
            progress(i + 1, n)
    extra = {k: [str(int(v)) for v in vals] for k, vals in protocol.labels.items()}
    return AssemblyData(joints, ins, tip, extra)


def true_marker_mm(rng: RNGLike = 0, nominal_mm=DEFAULT_MARKER_MM) -> np.ndarray:
    """Where ``trusbot simulate probe --seed SEED`` mounts the marker in {P}, mm (3,).

    The nominal position plus a mounting error of :data:`MARKER_MOUNTING_SD_MM` per axis, drawn
    from its own stream of the seed (``rng``: the seed, or a Generator it is drawn from); the
    twin's other draws are unchanged.
    """
    seeds = seeds_for(rng, "probe")  # the tracker's stream is (seed, 1, k); the marker's (seed, 2, k)
    rng = np.random.default_rng([seeds.tracker[0], 2, seeds.tracker[2]])
    return np.asarray(nominal_mm, float).reshape(3) + rng.normal(0.0, MARKER_MOUNTING_SD_MM, 3)


def run_probe_protocol(robot: VirtualRobot, protocol: ProbeProtocol, *, marker_mm=None,
                       progress: Progress | None = None) -> ProbeData:
    """Move the probe through ``protocol`` and record its encoder joints and the marker.

    The needle is retracted first (the probe may not move with it inserted); the positioner
    holds still.

    Parameters
    ----------
    robot : VirtualRobot
    protocol : ProbeProtocol
    marker_mm : (3,) array_like, optional
        Where the marker really is in {P}, mm (default: the protocol's nominal position).

    progress : Progress, optional
        ``progress(done, total)`` after each pose (:mod:`trusbot.progress`).

    Returns
    -------
    ProbeData
        Joints as read back from the encoders; marker readings in the base frame; the protocol's
        labels as extra columns.
    """
    q = make_ready(robot)
    marker = np.asarray(protocol.marker_mm if marker_mm is None else marker_mm, float).reshape(3)
    n = len(protocol)
    joints, readings = np.empty((n, 2)), np.empty((n, 3))
    for i, pose in enumerate(protocol.joints):
        q[0:2] = pose
        robot.move_joints(q)
        q = robot.read_joints()
        joints[i] = q[0:2]
        readings[i] = robot.measure_probe(marker)
        if progress:
            progress(i + 1, n)
    extra = {k: [str(int(v)) for v in vals] for k, vals in protocol.labels.items()}
    return ProbeData(joints, readings, extra)


def run_needle_protocol(robot: VirtualRobot, protocol: NeedleProtocol,
                        command_model: Calibration | None = None, progress: Progress | None = None
                        ) -> NeedleData:
    """Run the needle protocol: at each planned positioner pose, the guide line, then every depth × rotation.

    The positioner poses are planned with ``command_model`` (nominal by default). Before each
    positioner move the needle is retracted, as its own move (DESIGN §9); within a pose it
    only advances. At each pose, needle retracted, the tracker reads the guide line once: T2
    and the guide-line point ``tip_distance_mm`` beyond it (:meth:`VirtualRobot.measure_needle`,
    which the needle driver's errors do not move, as in the assembly protocol); then the needle
    tip at each depth × rotation. The needle calibration then refers the tip to the measured
    guide, so the positioner's pose errors (sag, backlash, repeatability) cancel. The probe
    holds still. The needle is retracted at the end. ``progress(done, total)`` after each row
    (:mod:`trusbot.progress`).

    Returns
    -------
    NeedleData
        Encoder joints, tracker readings of the needle tip, the measured guide line of each
        row's pose (``ins_mm``, ``guide_mm``); ``pose``, ``depth`` and ``rotation`` indices as
        extra columns.
    """
    q = make_ready(robot)
    poses = protocol.positioner_joints(robot.geometry, command_model)
    k, depth, rotation = protocol.rows()
    n = k.size
    positioner, needle, tip = np.empty((n, 4)), np.empty((n, 2)), np.empty((n, 3))
    ins, guide = np.empty((n, 3)), np.empty((n, 3))
    current = -1
    pose_ins = pose_guide = np.full(3, np.nan)
    for i in range(n):
        if k[i] != current:
            if needle_inserted(q):
                q = retracted(q)
                retract_needle(robot)
            q[2:6] = poses[k[i]]
            robot.move_joints(q)
            current = int(k[i])
            pose_ins, pose_guide = robot.measure_needle()  # needle retracted: the guide line itself
        robot.move_joints(insert_holding(q, np.r_[np.zeros(6), rotation[i], depth[i]]))
        q = robot.read_joints()
        positioner[i], needle[i] = q[2:6], q[6:8]
        tip[i] = robot.measure_needle_tip()
        ins[i], guide[i] = pose_ins, pose_guide
        if progress:
            progress(i + 1, n)
    if needle_inserted(q):
        retract_needle(robot)
    d = np.searchsorted(protocol.depths_mm, depth)
    r = np.searchsorted(protocol.rotations_rad, rotation)
    extra = {"pose": [str(int(v)) for v in k], "depth": [str(int(v)) for v in d],
             "rotation": [str(int(v)) for v in r]}
    return NeedleData(positioner, needle, tip, extra, ins_mm=ins, guide_mm=guide)
