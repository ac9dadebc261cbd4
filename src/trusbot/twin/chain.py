"""The whole chain on the twin: registration from needle-tip fiducials and the tip-error budget.

On the demo's twin, with its MAP calibration (the one that carries a covariance):
needle-tip fiducials seen in the twin's TRUS image (which has a true registration
error), the registration and its FRE/TRE, targets picked in the image, each planned,
its 95 % tip error predicted and then driven on the twin and measured against where
the target truly is; and the predicted 95 % radius over the insertion plane (a
vertical needle to each point of a grid). Every number is computed here.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..calibration.registration import register
from ..errors import UnreachableError
from ..insertion import retract_needle
from ..params import Calibration, RobotGeometry
from ..randomness import RNGLike, seed_from
from .coverage import sagittal_target
from .imaging import TRUSImage, collect_fiducials, fiducial_joints, move_to_plan
from .robot import VirtualRobot
from ..uncertainty import Topic, plan_with_budget, robot_tip_covariance, sources_from_calibration

__all__ = ["run_chain"]


def run_chain(robot: VirtualRobot, calibration: Calibration, geometry: RobotGeometry, *,
              rng: RNGLike = 0, n_targets: int = 20, grid_points: int = 15,
              n_plane_targets: int = 10) -> dict:
    """Registration, predicted against actual tip errors, and the radius map (results.json part).

    Parameters
    ----------
    robot : VirtualRobot
        The demo's twin, homed.
    calibration : Calibration
        Its MAP calibration (stages and assembly, with covariances).
    geometry : RobotGeometry
    rng : int, numpy.random.Generator or None
        Seeds the image's localisation noise and the targets (streams of one seed,
        :mod:`trusbot.randomness`).
    n_targets : int
        Targets picked in the registered 3-D image and driven.
    n_plane_targets : int
        Targets picked in the probe's sagittal image (the probe turned and moved to show them,
        the lesion where the true probe puts the image point, the plan mapping it with the
        calibrated probe; no registration) and driven.
    grid_points : int
        Per side of the insertion-plane grid of the radius map.
    """
    seed = seed_from(rng)
    rng = np.random.default_rng([seed, 31])
    image = TRUSImage.with_error(geometry, rng=seed)
    fid = collect_fiducials(robot, image, calibration)
    robot_sources = sources_from_calibration(calibration, joint_resolution=robot.drive.resolution())
    base_cov = robot_tip_covariance(fiducial_joints(fid), robot_sources, geometry=geometry,
                                    calibration=calibration)
    reg = register(fid.image_mm, fid.base_mm, lines=fid.lines, base_covariance_mm2=base_cov)
    sources = sources_from_calibration(calibration, joint_resolution=robot.drive.resolution(),
                                       registration=reg, fiducial_joints=fiducial_joints(fid))
    # every plan's budget through the one call the CLI and the BRP server make
    ask: dict[str, Any] = dict(geometry=geometry, calibration=calibration, joint_resolution=robot.resolution,
                               registration=reg, fiducial_joints=fiducial_joints(fid))
    true_T = image.true_base_from_image
    rows = []
    r = 18.0 * np.sqrt(rng.uniform(0, 1, n_targets))
    a = rng.uniform(0, 2 * np.pi, n_targets)
    true_targets = np.column_stack([r * np.cos(a), r * np.sin(a), rng.uniform(-220.0, -170.0, n_targets)])
    for t_true in true_targets:
        image_point = image.true_image_from_base[:3, :3] @ t_true + image.true_image_from_base[:3, 3]
        target = reg.to_base(image_point)
        try:
            planned = plan_with_budget(image_mm=image_point, current=robot.read_joints(), **ask)
        except UnreachableError:
            continue
        p, budget = planned.plan, planned.budget
        move_to_plan(robot, p.joints)
        error = robot.true_needle_tip() - t_true
        rows.append({"image_mm": image_point.tolist(), "target_mm": target.tolist(),
                     "true_target_mm": t_true.tolist(),
                     "predicted_95_mm": float(budget.radius_mm),
                     "actual_error_mm": float(np.linalg.norm(error)),
                     "inside_95": bool(budget.contains(error)),
                     "contributions_95_mm": budget.to_dict()["contributions_95_mm"]})
    plane_rows = []
    plane_sources = sources_from_calibration(calibration, joint_resolution=robot.drive.resolution())
    r = 18.0 * np.sqrt(rng.uniform(0, 1, n_plane_targets))
    a = rng.uniform(0, 2 * np.pi, n_plane_targets)
    near = np.column_stack([r * np.cos(a), r * np.sin(a), rng.uniform(-220.0, -170.0, n_plane_targets)])
    for t_near in near:
        try:
            lesion, p, budget = sagittal_target(robot, t_near, calibration, None, geometry)
        except UnreachableError:
            continue
        move_to_plan(robot, p.joints)
        error = robot.true_needle_tip() - lesion
        plane_rows.append({"plane": "sagittal", "target_mm": p.target_mm.tolist(),
                           "true_target_mm": lesion.tolist(),
                           "probe_joints": [float(p.joints[0]), float(p.joints[1])],
                           "predicted_95_mm": float(budget.radius_mm),
                           "actual_error_mm": float(np.linalg.norm(error)),
                           "inside_95": bool(budget.contains(error)),
                           "contributions_95_mm": budget.to_dict()["contributions_95_mm"],
                           "sources": budget.sources})
    retract_needle(robot)
    # the radius map: a vertical needle to each point of the insertion plane
    half = 0.5 * 50.0
    xs = np.linspace(-half, half, grid_points)
    radius = np.full((grid_points, grid_points), np.nan)
    for i, y in enumerate(xs):
        for j, x in enumerate(xs):
            t = np.array([x, y, geometry.insertion_plane_z_mm])
            if np.hypot(x, y) > half:
                continue
            try:
                planned = plan_with_budget(image_mm=reg.image_from_base[:3, :3] @ t + reg.image_from_base[:3, 3],
                                           **ask)
            except UnreachableError:
                continue
            radius[i, j] = float(planned.budget.radius_mm)
    inside = [row["inside_95"] for row in rows]
    plane_inside = [row["inside_95"] for row in plane_rows]
    return {
        "registration": {**{k: v for k, v in reg.to_dict().items()
                            if k not in ("fiducials_base_mm", "fiducials_image_mm", "base_covariance_mm2")},
                         "true_base_from_image": true_T.tolist(),
                         "translation_error_found_mm": float(np.linalg.norm(
                             reg.base_from_image[:3, 3] - true_T[:3, 3]))},
        "targets": rows,
        "coverage_95": float(np.mean(inside)) if inside else None,
        "plane_targets": plane_rows,
        "plane_coverage_95": float(np.mean(plane_inside)) if plane_inside else None,
        "contributions_median_95_mm": _median_contributions(rows),
        "plane_contributions_median_95_mm": _median_contributions(plane_rows),
        # where each part's parameter covariance came from, per kind of target
        "sources": {"registered_image": dict(sources.origin), "sagittal_image": dict(plane_sources.origin)},
        "radius_map": {"z_mm": geometry.insertion_plane_z_mm, "x_mm": xs.tolist(), "y_mm": xs.tolist(),
                       "radius_95_mm": radius.tolist(),
                       "median_radius_95_mm": float(np.nanmedian(radius)),
                       "max_radius_95_mm": float(np.nanmax(radius))},
        # the probe's covariance concerns image-plane targets, not these registered ones
        "assumptions": [str(a) for a in sources.assumptions_about(excluding=(Topic.PROBE,))],
    }


def _median_contributions(rows: list[dict]) -> dict:
    """Median over targets of each source's own 95 % radius, mm."""
    names = sorted({k for row in rows for k in row["contributions_95_mm"]})
    return {k: float(np.median([row["contributions_95_mm"].get(k, 0.0) for row in rows])) for k in names}

