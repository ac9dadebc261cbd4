"""A plan asked for as a user gives the target, and its report: ``trusbot plan`` in one call.

The target comes in one of four ways: in the base frame, in the registered 3-D image, or in
the probe's sagittal or transverse image (with the probe's joints when the image was taken).
:func:`plan_request` picks the way given, plans it and predicts its tip error through
:func:`~trusbot.uncertainty.budget.plan_with_budget` (the one call of the CLI, BRP and the demo);
:func:`plan_document` is the JSON-ready report of the result.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from ..calibration.registration import Registration
from ..errors import ConfigError
from ..params import Calibration, RobotGeometry
from .budget import BudgetedPlan, ImageTarget, plan_with_budget

__all__ = ["POSITIONER_PARTS", "calibration_parts", "plan_request", "plan_document"]

#: The calibration parts every plan uses (the probe's too when the target is in an image plane).
POSITIONER_PARTS = ("stages.top", "stages.bottom", "assembly", "needle")


def calibration_parts(*, in_image_plane: bool) -> list[str]:
    """The calibration parts a plan uses.

    Parameters
    ----------
    in_image_plane : bool
        The target is picked in the probe's sagittal or transverse image.

    Returns
    -------
    list of str
        :data:`POSITIONER_PARTS`, and ``probe`` for an image-plane target.
    """
    return [*POSITIONER_PARTS, *(["probe"] if in_image_plane else [])]


def plan_request(*, target_mm: np.ndarray | None = None, image_mm: np.ndarray | None = None,
                 sagittal_mm: np.ndarray | None = None, transverse_mm: np.ndarray | None = None,
                 probe_rotation_rad: float = 0.0, probe_translation_mm: float = 0.0,
                 registration: Registration | None = None, geometry: RobotGeometry = RobotGeometry(),
                 calibration: Calibration | None = None, joint_resolution: np.ndarray | None,
                 entry: np.ndarray | None = None, direction: np.ndarray | None = None) -> BudgetedPlan:
    """Plan the one target given, and predict its tip error.

    Parameters
    ----------
    target_mm : array_like, shape (3,), optional
        The target in the base frame, mm.
    image_mm : array_like, shape (3,), optional
        Instead: in the registered 3-D image, mm (needs ``registration``).
    sagittal_mm, transverse_mm : array_like, shape (2,), optional
        Instead: in the probe's sagittal (u, v) or transverse (a, b) image, mm, taken with the
        probe at ``probe_rotation_rad`` (rad) and ``probe_translation_mm`` (mm).
    probe_rotation_rad, probe_translation_mm : float
        The probe's joints when an image-plane target was picked.
    registration : Registration, optional
        The image-to-base registration of ``image_mm``; its TRE enters the budget.
    geometry : RobotGeometry
        The designed geometry planned with (mm, rad).
    calibration : Calibration, optional
        The model planned with (nominal when omitted); its uncertainty gives the budget.
    joint_resolution : ndarray, shape (8,), or None
        One encoder count of each joint (rad or mm), keyword-only without a default as in
        :func:`~trusbot.uncertainty.budget.plan_with_budget`.
    entry, direction : array_like, shape (3,), optional
        As :func:`~trusbot.planning.plan` (mm; a unit vector).

    Returns
    -------
    BudgetedPlan
        The plan (eight joints, rad and mm) and its tip-error budget (mm), as
        :func:`~trusbot.uncertainty.budget.plan_with_budget` gives them.

    Raises
    ------
    ConfigError
        Not exactly one target, or ``image_mm`` without ``registration``.
    UnreachableError
        As :func:`~trusbot.planning.plan`.
    """
    given = [x is not None for x in (target_mm, image_mm, sagittal_mm, transverse_mm)]
    if sum(given) != 1:
        raise ConfigError("a plan needs exactly one target: in the base frame, the 3-D image, or the "
                          "sagittal or transverse image")
    if image_mm is not None and registration is None:
        raise ConfigError("a target in the 3-D image needs the image's registration")
    ask: dict = dict(entry=entry, direction=direction, geometry=geometry, calibration=calibration,
                     joint_resolution=joint_resolution)
    if image_mm is not None:
        return plan_with_budget(image_mm=np.asarray(image_mm, float), registration=registration, **ask)
    if target_mm is not None:
        return plan_with_budget(np.asarray(target_mm, float), **ask)
    plane: Literal["sagittal", "transverse"] = "sagittal" if sagittal_mm is not None else "transverse"
    point = sagittal_mm if sagittal_mm is not None else transverse_mm
    return plan_with_budget(image_target=ImageTarget(plane, np.asarray(point, float), float(probe_rotation_rad),
                                                     float(probe_translation_mm)), **ask)


def plan_document(planned: BudgetedPlan, **extra) -> dict:
    """The JSON-ready report of a plan: its joints and geometry, ``extra``, its tip-error budget.

    Parameters
    ----------
    planned : BudgetedPlan
        What :func:`plan_request` returned.
    **extra
        Fields put after the plan's own (the CLI's ``calibration``).

    Returns
    -------
    dict
        :meth:`~trusbot.planning.Plan.to_dict`, ``extra``, the budget's ``to_dict`` and, where a
        part is uncalibrated, ``tip_error_reason``.
    """
    doc = {**planned.plan.to_dict(), **extra, **planned.budget.to_dict()}
    if planned.reason is not None:
        doc["tip_error_reason"] = planned.reason
    return doc
