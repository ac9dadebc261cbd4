"""Does the predicted 95 % tip-error ellipsoid hold? The whole chain on twin robots.

One trial is one twin robot whose true errors are drawn from the manufacturing
tolerances (the MAP prior), with its own true registration error: home; the
single-stage protocol on both stages and their MAP calibrations; the assembly
protocol and its MAP calibration; fiducials (needle tip seen in the image) and
the registration; then targets picked in the image, planned with the
calibration and registration, driven on the twin. For each target the true tip
is compared with where the target truly is, and with the budget
(:func:`trusbot.uncertainty.tip_error_budget`) predicted before the move.

A robot whose drawn lengths make a protocol pose jam at its true singular Δ is
drawn again (counted in ``redrawn``): such a stage would be rejected at assembly.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Callable, Literal

import numpy as np
from scipy import stats

from ..calibration import CalibrationOptions, calibrate_assembly, calibrate_stage
from ..tolerances import ManufacturingTolerances
from ..calibration.registration import register
from ..calibration.two_step import calibration_from_results
from ..errors import HardwareFault, UnreachableError
from ..kinematics.probe import base_to_sagittal, probe_joints_for_target
from ..params import AssemblyErrors, Calibration, NeedleErrors, ProbeErrors, RobotGeometry, StageErrors
from ..planning import plan, plan_from_image
from ..randomness import RNGLike, as_generator, seed_from
from ..uncertainty import (ImageTarget, mahalanobis2, robot_tip_covariance, sources_from_calibration,
                           tip_error_budget)
from .experiments import run_assembly_protocol, run_stage_protocol
from .imaging import TRUSImage, collect_fiducials, fiducial_joints, move_to_plan
from ..protocols import assembly_protocol, single_stage_protocol
from .robot import VirtualRobot

__all__ = ["CoverageResult", "draw_truth", "coverage_trial", "coverage_study", "SerialStep"]


@dataclass
class CoverageResult:
    """Per target: squared Mahalanobis distance of the true error, the 95 % radius, |error|.

    Attributes
    ----------
    mahalanobis2, radius_95_mm, error_mm : ndarray, shape (n,)
    robot : ndarray of int, shape (n,)
        Which trial each target belongs to.
    fre_mm, tre_mm : list of float
        Per trial: the registration's FRE and its predicted TRE at the fiducial centroid.
    redrawn : int
        Robots drawn again because a protocol pose jammed.
    unreachable : int
        Targets the plan refused (skipped).
    """

    mahalanobis2: np.ndarray
    radius_95_mm: np.ndarray
    error_mm: np.ndarray
    robot: np.ndarray
    fre_mm: list = field(default_factory=list)
    tre_mm: list = field(default_factory=list)
    redrawn: int = 0
    unreachable: int = 0

    @property
    def coverage(self) -> float:
        """Fraction of targets whose true tip lies inside the predicted 95 % ellipsoid."""
        return float(np.mean(self.mahalanobis2 <= stats.chi2.ppf(0.95, 3)))

    def to_dict(self) -> dict:
        return {"coverage_95": self.coverage, "n_targets": int(self.mahalanobis2.size),
                "n_robots": int(len(self.fre_mm)), "redrawn": self.redrawn,
                "unreachable": self.unreachable,
                "median_radius_95_mm": float(np.median(self.radius_95_mm)),
                "median_error_mm": float(np.median(self.error_mm)),
                "mean_fre_mm": float(np.mean(self.fre_mm)), "mean_tre_mm": float(np.mean(self.tre_mm))}


def draw_truth(rng: RNGLike = None,
               tolerances: ManufacturingTolerances = ManufacturingTolerances(), *,
               serial_rng: RNGLike | None = None) -> Calibration:
    """True errors of one robot drawn from the tolerances (Gaussian, 1 σ each; ``rng`` one stream).

    The positioner's errors come from ``rng``; with ``serial_rng`` the probe manipulator's and
    the needle driver's too (their own stream, so a robot's positioner is the same with or
    without them); without it they are zero.
    """
    rng = as_generator(rng)
    sd = tolerances.stage_sd()
    cal = Calibration(top=StageErrors.from_array(rng.normal(0.0, sd)),
                      bottom=StageErrors.from_array(rng.normal(0.0, sd)),
                      assembly=AssemblyErrors.from_array(rng.normal(0.0, tolerances.assembly_sd())),
                      meta={"source": "drawn from the manufacturing tolerances"})
    if serial_rng is None:
        return cal
    serial = as_generator(serial_rng)
    return dataclasses.replace(cal, probe=ProbeErrors.from_array(serial.normal(0.0, tolerances.probe_sd())),
                               needle=NeedleErrors.from_array(serial.normal(0.0, tolerances.needle_sd())))


def _targets(rng: np.random.Generator, n: int) -> np.ndarray:
    """Targets over the prostate volume in the base frame, (n, 3) mm."""
    r = 18.0 * np.sqrt(rng.uniform(0, 1, n))
    a = rng.uniform(0, 2 * np.pi, n)
    return np.column_stack([r * np.cos(a), r * np.sin(a), rng.uniform(-220.0, -170.0, n)])


#: A serial calibration step of a trial: ``(robot, calibration) -> calibration`` with the part
#: added (its errors and ``meta["covariance"][part]``), run on the homed twin.
SerialStep = Callable[[VirtualRobot, Calibration], Calibration]


def coverage_trial(rng: RNGLike = 0, *, scenario: str = "paper", n_targets: int = 10,
                   geometry: RobotGeometry = RobotGeometry(), image_sigma_mm: float = 0.3,
                   stage_protocol=None, max_redraws: int = 20, serial_errors: bool = True,
                   needle_step: SerialStep | None = None, probe_step: SerialStep | None = None,
                   targets: Literal["image", "sagittal"] = "image", joint_registration: bool = True):
    """One twin robot through the whole chain; returns per-target arrays and registration figures.

    ``rng`` seeds the robot drawn, its twin and the image (streams of one seed, :mod:`trusbot.randomness`).

    Parameters
    ----------
    serial_errors : bool
        Draw the probe's and the needle driver's true errors from the tolerances too.
    needle_step, probe_step : callable, optional
        Calibrate the needle driver (after the positioner) and the probe (for
        ``targets="sagittal"``) on the twin; without one the part stays uncalibrated and the
        budget takes its tolerances.
    targets : {"image", "sagittal"}
        Where the targets are picked: in the registered 3-D image (fiducials, registration),
        or in the probe's sagittal plane at probe joints that show them (the probe's
        calibration maps them; no registration).
    joint_registration : bool
        Give the budget the fiducials' joints (needle-tip fiducials share the robot's
        parameter error, :mod:`trusbot.uncertainty`); False treats the two as independent.

    Returns
    -------
    dict
        ``mahalanobis2``, ``radius_95_mm``, ``error_mm`` (arrays (k,)), ``fre_mm``, ``tre_mm``
        (NaN without a registration), ``redrawn``, ``unreachable``.
    """
    seed = seed_from(rng)
    draws = np.random.default_rng([seed, 4242])
    serial_draws = np.random.default_rng([seed, 4243]) if serial_errors else None
    protocol = stage_protocol or single_stage_protocol()
    options = CalibrationOptions()
    redrawn = 0
    image = fid = None
    for _attempt in range(max_redraws + 1):
        robot = VirtualRobot(geometry, truth=draw_truth(draws, serial_rng=serial_draws),
                             scenario=scenario, rng=seed)
        try:
            robot.home()
            results = {s: calibrate_stage(run_stage_protocol(robot, s, protocol), "map",
                                          geometry=geometry.stage(s), options=options)
                       for s in ("top", "bottom")}
            stages = calibration_from_results(results["top"], results["bottom"])
            asm = calibrate_assembly(run_assembly_protocol(robot, assembly_protocol()), stages, "map",
                                     geometry=geometry, options=options)
            cal = calibration_from_results(results["top"], results["bottom"], asm)
            if needle_step is not None:
                cal = needle_step(robot, cal)
            if probe_step is not None and targets == "sagittal":
                cal = probe_step(robot, cal)
            image = TRUSImage.with_error(geometry, rotation_rad=draws.normal(0.0, 0.02, 3),
                                         translation_mm=draws.normal(0.0, 2.0, 3),
                                         sigma_mm=image_sigma_mm, rng=seed)
            if targets == "image":
                fid = collect_fiducials(robot, image, cal)
            break
        except (HardwareFault, UnreachableError):
            redrawn += 1
    else:  # pragma: no cover - 20 jams in a row would mean the tolerances are absurd
        raise RuntimeError(f"no workable robot in {max_redraws + 1} draws (seed {seed})")
    reg = None
    fid_joints = None
    if fid is not None:
        robot_sources = sources_from_calibration(cal, joint_resolution=robot.drive.resolution())
        fid_joints = fiducial_joints(fid)
        base_cov = robot_tip_covariance(fid_joints, robot_sources, geometry=geometry, calibration=cal)
        reg = register(fid.image_mm, fid.base_mm, base_covariance_mm2=base_cov)
    sources = sources_from_calibration(cal, registration=reg, joint_resolution=robot.drive.resolution(),
                                       fiducial_joints=fid_joints if joint_registration else None)
    m2, radius, err = [], [], []
    unreachable = 0
    for true_target in _targets(draws, n_targets):
        try:
            if targets == "image":
                assert image is not None and reg is not None
                # the lesion as the image shows it (picked exactly: its error is the registration's)
                image_point = (np.linalg.inv(image.true_base_from_image) @ np.append(true_target, 1.0))[:3]
                lesion = image.true_base(image_point)
                target = reg.to_base(image_point)
                p = plan(target, geometry=geometry, calibration=cal, current=robot.read_joints())
                budget = tip_error_budget(p.joints, sources, geometry=geometry, calibration=cal,
                                          target_mm=target)
            else:
                lesion, p, budget = _sagittal_target(robot, true_target, cal, sources, geometry)
        except UnreachableError:
            unreachable += 1
            continue
        move_to_plan(robot, p.joints)
        e = robot.true_needle_tip() - lesion
        m2.append(float(mahalanobis2(e, budget.covariance_mm2)))
        radius.append(float(budget.radius_mm))
        err.append(float(np.linalg.norm(e)))
    tre = math.nan if reg is None else float(reg.predicted_tre_mm(reg.fiducials_base_mm.mean(0)))
    return {"mahalanobis2": np.array(m2), "radius_95_mm": np.array(radius), "error_mm": np.array(err),
            "fre_mm": math.nan if reg is None else reg.fre_mm, "tre_mm": tre,
            "redrawn": redrawn, "unreachable": unreachable}


def _sagittal_target(robot: VirtualRobot, near_mm: np.ndarray, cal: Calibration, sources, geometry):
    """A lesion seen in the sagittal image, planned from its image point: (lesion, plan, budget).

    The probe is turned and moved (design model) to show the region near ``near_mm``; the
    lesion is the image point there, where the TRUE probe puts it; the plan maps the same
    image point with the calibrated probe, at the joints the encoders read.
    """
    rotation, translation = probe_joints_for_target(near_mm, geometry.probe)
    q = robot.read_joints()
    q[7] = 0.0
    robot.move_joints(q)
    q[0], q[1] = rotation, translation
    robot.move_joints(q)
    read = robot.read_joints()
    uv = base_to_sagittal(near_mm, read[0], read[1], geometry.probe)
    picked = ImageTarget("sagittal", uv, float(read[0]), float(read[1]))
    lesion = robot.true_probe_point(picked.in_probe_frame(geometry.probe))
    p = plan_from_image(uv, "sagittal", picked.probe_rotation_rad, picked.probe_translation_mm,
                        geometry=geometry, calibration=cal, current=read)
    budget = tip_error_budget(p.joints, sources, geometry=geometry, calibration=cal,
                              target_mm=p.target_mm, image_target=picked)
    return lesion, p, budget


def coverage_study(seeds, **kwargs) -> CoverageResult:
    """:func:`coverage_trial` over several seeds (its ``rng``, one trial each), pooled."""
    trials = [coverage_trial(int(s), **kwargs) for s in seeds]
    return CoverageResult(
        mahalanobis2=np.concatenate([t["mahalanobis2"] for t in trials]),
        radius_95_mm=np.concatenate([t["radius_95_mm"] for t in trials]),
        error_mm=np.concatenate([t["error_mm"] for t in trials]),
        robot=np.concatenate([np.full(t["error_mm"].size, i) for i, t in enumerate(trials)]),
        fre_mm=[t["fre_mm"] for t in trials], tre_mm=[t["tre_mm"] for t in trials],
        redrawn=sum(t["redrawn"] for t in trials), unreachable=sum(t["unreachable"] for t in trials))
