"""Does the predicted 95 % tip-error ellipsoid hold? The whole chain on twin robots.

One trial is one twin robot whose true errors are drawn from the manufacturing
tolerances (the MAP prior), with its own true registration error: home; the
single-stage protocol on both stages and their MAP calibrations; the assembly
protocol and its MAP calibration; fiducials (needle tip seen in the image) and
the registration; then targets picked in the image, planned with the
calibration and registration, driven on the twin. For each target the true tip
is compared with where the target truly is, and with the budget
(:func:`trusbot.uncertainty.plan_with_budget`, as the CLI and the BRP server ask) predicted before
the move.

A robot whose drawn lengths make a protocol pose jam at its true singular Δ is
drawn again (counted in ``redrawn``): such a stage would be rejected at assembly.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy import stats

from ..calibration import CalibrationOptions, calibrate_assembly, calibrate_stage, with_result
from ..calibration.serial import calibrate_needle, calibrate_probe
from ..tolerances import ManufacturingTolerances
from ..calibration.registration import register
from ..calibration.two_step import calibration_from_results
from ..errors import HardwareFault, UnreachableError
from ..kinematics.probe import base_to_sagittal, probe_joints_for_target
from ..kinematics.stage_fk import singularity_margin_rad
from ..params import AssemblyErrors, Calibration, NeedleErrors, ProbeErrors, RobotGeometry, StageErrors
from ..randomness import RNGLike, as_generator, seed_from
from ..uncertainty import (ErrorSources, ImageTarget, mahalanobis2, plan_with_budget, robot_tip_covariance,
                           sources_from_calibration, workable_stage_prior)
from .experiments import (MARKER_MOUNTING_SD_MM, run_assembly_protocol, run_needle_protocol,
                          run_probe_protocol, run_stage_protocol)
from .imaging import TRUSImage, collect_fiducials, fiducial_joints, move_to_plan, turn_probe
from ..protocols import (DEFAULT_MARKER_MM, assembly_protocol, needle_protocol, probe_protocol,
                         single_stage_protocol)
from .robot import DriveConfig, VirtualRobot

__all__ = ["CoverageResult", "draw_truth", "coverage_trial", "coverage_study", "calibrate_needle_on_twin",
           "calibrate_probe_on_twin", "sagittal_target", "uncalibrated_trial", "uncalibrated_study"]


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
        Targets the plan refused, or whose move the true mechanism refused (a stage its load
        twists past its singular Δ): skipped.
    misfit : list of str
        Per trial, the parts whose misfit test entered the budget as model error (``top``,
        ``bottom``, ``tip``), comma-separated; empty where none did.
    """

    mahalanobis2: np.ndarray
    radius_95_mm: np.ndarray
    error_mm: np.ndarray
    robot: np.ndarray
    fre_mm: list = field(default_factory=list)
    tre_mm: list = field(default_factory=list)
    redrawn: int = 0
    unreachable: int = 0
    misfit: list = field(default_factory=list)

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
                "mean_fre_mm": _mean(self.fre_mm), "mean_tre_mm": _mean(self.tre_mm)}


def _mean(values: list) -> float | None:
    """Mean of the registrations' figures; None for trials without a registration (plane targets)."""
    x = np.asarray(values, float)
    return float(np.mean(x)) if x.size and np.all(np.isfinite(x)) else None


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


def calibrate_needle_on_twin(robot: VirtualRobot, calibration: Calibration,
                             options: CalibrationOptions = CalibrationOptions()) -> Calibration:
    """The needle driver's protocol on the twin and its MAP calibration, added to ``calibration``.

    :func:`~trusbot.twin.experiments.run_needle_protocol` planned with the calibrated positioner,
    :func:`~trusbot.calibration.serial.calibrate_needle` against it; the result (errors, covariance)
    stored by :func:`~trusbot.calibration.two_step.with_result`.

    The protocol measures the guide line at each pose, so the fit refers the tip to it and the
    residual is the tracker's. It still takes one residual scale per axis
    (``sigma_per_component``): for data fitted against the positioner's model instead (files
    without the guide columns) the tip's scatter is the positioner's, in the stage planes (about
    1 mm in x and y in the ``paper`` scenario, a few hundredths along a near-vertical needle),
    and one scale for all would spread it over the needle's length errors (ds0, dscale),
    over-stating their sd some twentyfold.
    """
    data = run_needle_protocol(robot, needle_protocol(geometry=robot.geometry), calibration)
    result = calibrate_needle(data, calibration, "map", geometry=robot.geometry,
                              options=dataclasses.replace(options, sigma_per_component=True))
    return with_result(calibration, "needle", result)


def calibrate_probe_on_twin(robot: VirtualRobot, calibration: Calibration, marker_mm: np.ndarray,
                            options: CalibrationOptions = CalibrationOptions()) -> Calibration:
    """The probe's protocol with a marker truly at ``marker_mm`` in {P}, and its MAP calibration.

    The fit knows only the marker's nominal position (:data:`~trusbot.protocols.DEFAULT_MARKER_MM`)
    and finds the true one as a nuisance parameter; the zero offsets the marker cannot show
    (``dalpha``, ``ds``) keep their prior, and so their covariance.
    """
    protocol = probe_protocol(geometry=robot.geometry.probe)
    data = run_probe_protocol(robot, protocol, marker_mm=marker_mm)
    result = calibrate_probe(data, "map", geometry=robot.geometry, marker_mm=protocol.marker_mm,
                             options=options)
    return with_result(calibration, "probe", result)


def coverage_trial(rng: RNGLike = 0, *, scenario: str = "paper", n_targets: int = 10,
                   geometry: RobotGeometry = RobotGeometry(), image_sigma_mm: float = 0.3,
                   stage_protocol=None, max_redraws: int = 20, serial_errors: bool = True,
                   serial_calibration: bool = True, targets: Literal["image", "sagittal", "base"] = "image",
                   joint_registration: bool = True, serial_in_budget: bool = True,
                   model: Literal["kinematic", "compliance", "auto"] = "kinematic"):
    """One twin robot through the whole chain; returns per-target arrays and registration figures.

    ``rng`` seeds the robot drawn, its twin and the image (streams of one seed, :mod:`trusbot.randomness`).

    Parameters
    ----------
    serial_errors : bool
        Draw the probe's and the needle driver's true errors from the tolerances too.
    serial_calibration : bool
        Calibrate the needle driver (after the positioner, :func:`calibrate_needle_on_twin`) and,
        for ``targets="sagittal"``, the probe (:func:`calibrate_probe_on_twin`, a marker mounted
        off its nominal place by ``MARKER_MOUNTING_SD_MM``); without, they stay uncalibrated and
        the budget takes their tolerances.
    targets : {"image", "sagittal", "base"}
        Where the targets are picked: in the registered 3-D image (fiducials, registration),
        or in the probe's sagittal plane at probe joints that show them (the probe's
        calibration maps them; no registration), or given in the base frame (the robot's own
        error alone, as ``trusbot plan --target``).
    joint_registration : bool
        Give the budget the fiducials' joints (needle-tip fiducials share the robot's
        parameter error, :mod:`trusbot.uncertainty`); False treats the two as independent.
    serial_in_budget : bool
        False leaves the probe's and the needle's covariances out of the budget (the
        positioner-only budget of before; with ``serial_errors=False`` that study as it was).
    model : {"kinematic", "compliance", "auto"}
        The stages' model (``calibrate stage --model``); the assembly is fitted on the
        stages' deflected model when a stage holds a compliance.

    Returns
    -------
    dict
        ``mahalanobis2``, ``radius_95_mm``, ``error_mm`` (arrays (k,)), ``fre_mm``, ``tre_mm``
        (NaN without a registration), ``redrawn``, ``unreachable``.
    """
    seed = seed_from(rng)
    draws = np.random.default_rng([seed, 4242])
    serial_draws = np.random.default_rng([seed, 4243]) if serial_errors else None
    protocols = {s: stage_protocol or single_stage_protocol(geometry=geometry.stage(s)) for s in ("top", "bottom")}
    options = CalibrationOptions()
    redrawn = 0
    image = fid = None
    for _attempt in range(max_redraws + 1):
        robot = VirtualRobot(geometry, truth=draw_truth(draws, serial_rng=serial_draws),
                             scenario=scenario, rng=seed)
        try:
            robot.home()
            results = {s: calibrate_stage(run_stage_protocol(robot, s, protocols[s]), "map",
                                          geometry=geometry.stage(s), options=options, model=model)
                       for s in ("top", "bottom")}
            stages = calibration_from_results(results["top"], results["bottom"])
            compliant = any(results[s].compliance is not None for s in ("top", "bottom"))
            asm = calibrate_assembly(run_assembly_protocol(robot, assembly_protocol()), stages, "map",
                                     geometry=geometry, options=options,
                                     model="compliance" if compliant else "kinematic")
            cal = calibration_from_results(results["top"], results["bottom"], asm)
            if serial_calibration:
                cal = calibrate_needle_on_twin(robot, cal, options)
                if targets == "sagittal":
                    marker = np.asarray(DEFAULT_MARKER_MM) + draws.normal(0.0, MARKER_MOUNTING_SD_MM, 3)
                    cal = calibrate_probe_on_twin(robot, cal, marker, options)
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
    if not serial_in_budget:
        sources = dataclasses.replace(sources, parameter_covariance={
            k: v for k, v in sources.parameter_covariance.items() if k not in ("probe", "needle")})
    m2, radius, err = [], [], []
    unreachable = 0
    for true_target in _targets(draws, n_targets):
        try:
            if targets == "image":
                assert image is not None and reg is not None
                # the lesion as the image shows it (picked exactly: its error is the registration's)
                image_point = (np.linalg.inv(image.true_base_from_image) @ np.append(true_target, 1.0))[:3]
                lesion = image.true_base(image_point)
                planned = plan_with_budget(image_mm=image_point, registration=reg, geometry=geometry,
                                           calibration=cal, current=robot.read_joints(),
                                           joint_resolution=robot.resolution, sources=sources)
                p, budget = planned.plan, planned.budget
            elif targets == "base":  # given in the base frame: no image, no registration
                lesion = true_target
                planned = plan_with_budget(true_target, geometry=geometry, calibration=cal,
                                           current=robot.read_joints(), joint_resolution=robot.resolution,
                                           sources=sources)
                p, budget = planned.plan, planned.budget
            else:
                lesion, p, budget = sagittal_target(robot, true_target, cal, sources, geometry)
        except UnreachableError:
            unreachable += 1
            continue
        try:
            move_to_plan(robot, p.joints)
        except HardwareFault:  # the true stage would jam there (under its load): refused, no tip
            unreachable += 1
            continue
        e = robot.true_needle_tip() - lesion
        m2.append(float(mahalanobis2(e, budget.covariance_mm2)))
        radius.append(float(budget.radius_mm))
        err.append(float(np.linalg.norm(e)))
    tre = math.nan if reg is None else float(reg.predicted_tre_mm(reg.fiducials_base_mm.mean(0)))
    return {"mahalanobis2": np.array(m2), "radius_95_mm": np.array(radius), "error_mm": np.array(err),
            "fre_mm": math.nan if reg is None else reg.fre_mm, "tre_mm": tre,
            "redrawn": redrawn, "unreachable": unreachable, "misfit": ",".join(sorted(sources.model_sigma_mm))}


def sagittal_target(robot: VirtualRobot, near_mm: np.ndarray, cal: Calibration, sources: ErrorSources | None,
                    geometry: RobotGeometry = RobotGeometry()):
    """A lesion seen in the sagittal image, planned from its image point: (lesion, plan, budget).

    The probe is turned and moved (design model) to show the region near ``near_mm``; the
    lesion is the image point there, where the TRUE probe puts it; the plan maps the same
    image point with the calibrated probe, at the joints the encoders read.
    """
    read = turn_probe(robot, *probe_joints_for_target(near_mm, geometry.probe))
    uv = base_to_sagittal(near_mm, read[0], read[1], geometry.probe)
    picked = ImageTarget("sagittal", uv, float(read[0]), float(read[1]))
    lesion = robot.true_probe_point(picked.in_probe_frame(geometry.probe))
    planned = plan_with_budget(image_target=picked, geometry=geometry, calibration=cal, current=read,
                               joint_resolution=robot.resolution, sources=sources)
    p, budget = planned.plan, planned.budget
    return lesion, p, budget


def coverage_study(seeds, **kwargs) -> CoverageResult:
    """:func:`coverage_trial` over several seeds (its ``rng``, one trial each), pooled."""
    return _pooled([coverage_trial(int(s), **kwargs) for s in seeds])


def _pooled(trials: list[dict]) -> CoverageResult:
    """The trials' per-target arrays end to end, each target tagged with its trial."""
    return CoverageResult(
        mahalanobis2=np.concatenate([t["mahalanobis2"] for t in trials]),
        radius_95_mm=np.concatenate([t["radius_95_mm"] for t in trials]),
        error_mm=np.concatenate([t["error_mm"] for t in trials]),
        robot=np.concatenate([np.full(t["error_mm"].size, i) for i, t in enumerate(trials)]),
        fre_mm=[t.get("fre_mm", math.nan) for t in trials], tre_mm=[t.get("tre_mm", math.nan) for t in trials],
        redrawn=sum(t["redrawn"] for t in trials), unreachable=sum(t["unreachable"] for t in trials),
        misfit=[t.get("misfit", "") for t in trials])


def uncalibrated_trial(rng: RNGLike = 0, *, scenario: str = "paper", n_targets: int = 10,
                       geometry: RobotGeometry = RobotGeometry(), truth: Calibration | None = None,
                       max_redraws: int = 20, workable_prior: bool = False) -> dict:
    """One twin robot planned with the design model (no calibration): is the budget of an
    uncalibrated plan (the manufacturing tolerances as every part's uncertainty) honest?

    ``truth`` fixes the robot (default: drawn from the tolerances, positioner and serial parts,
    as :func:`coverage_trial` draws them); targets in the base frame (no registration). A drawn
    robot that cannot be commissioned (a stage's true singular Δ inside its Δ range) is drawn
    again, as the protocols of :func:`coverage_trial` find it. ``workable_prior`` gives the
    budget the tolerances of a stage that moves through its Δ range
    (:func:`~trusbot.uncertainty.workable_stage_prior`) instead of the plain ones (`trusbot plan`'s).

    Returns
    -------
    dict
        ``mahalanobis2``, ``radius_95_mm``, ``error_mm`` (arrays (k,)), ``redrawn``, ``unreachable``.
    """
    seed = seed_from(rng)
    draws = np.random.default_rng([seed, 4242])
    serial_draws = np.random.default_rng([seed, 4243])
    nominal = Calibration()
    targets = _targets(np.random.default_rng([seed, 4244]), n_targets)
    sources = None
    if workable_prior:
        plain = sources_from_calibration(nominal, joint_resolution=DriveConfig().resolution())
        sd = ManufacturingTolerances().stage_sd()
        workable = {name: workable_stage_prior(geometry.stage(name), sd)[0] for name in ("top", "bottom")}
        sources = dataclasses.replace(plain, parameter_covariance={**plain.parameter_covariance, **workable})
    for redrawn in range(max_redraws + 1):
        robot = VirtualRobot(geometry, truth=truth if truth is not None else draw_truth(draws, serial_rng=serial_draws),
                             scenario=scenario, rng=seed)
        if truth is None and not _commissionable(robot.truth, geometry):
            continue
        m2, radius, err = [], [], []
        unreachable = 0
        try:
            robot.home()
            for target in targets:
                try:
                    planned = plan_with_budget(target, geometry=geometry, calibration=nominal,
                                               current=robot.read_joints(), joint_resolution=robot.resolution,
                                               sources=sources)
                except UnreachableError:
                    unreachable += 1
                    continue
                move_to_plan(robot, planned.plan.joints)
                e = robot.true_needle_tip() - target
                m2.append(float(mahalanobis2(e, planned.budget.covariance_mm2)))
                radius.append(float(planned.budget.radius_mm))
                err.append(float(np.linalg.norm(e)))
        except HardwareFault:
            if truth is not None:
                raise
            continue
        return {"mahalanobis2": np.array(m2), "radius_95_mm": np.array(radius), "error_mm": np.array(err),
                "redrawn": redrawn, "unreachable": unreachable}
    raise RuntimeError(f"no workable robot in {max_redraws + 1} draws (seed {seed})")  # pragma: no cover


def _commissionable(truth: Calibration, geometry: RobotGeometry) -> bool:
    """Whether both stages of a robot move through their whole Δ range (true singular Δ beyond
    it): one that jams inside it fails commissioning, as :func:`coverage_trial`'s protocols find."""
    for name in ("top", "bottom"):
        g = geometry.stage(name)
        q = np.array([0.0, g.delta_limits_rad[1]])
        if float(singularity_margin_rad(q, g, truth.stage(name))) <= 0.0:
            return False
    return True


def uncalibrated_study(seeds, **kwargs) -> CoverageResult:
    """:func:`uncalibrated_trial` over several seeds, pooled (no registration: FRE/TRE NaN)."""
    return _pooled([uncalibrated_trial(int(s), **kwargs) for s in seeds])
