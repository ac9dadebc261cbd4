"""The planner's result: :class:`Plan`, a batch of planned insertions with a status and a reason per target."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import TrusbotError
from ..kinematics.robot import joints_to_mapping

__all__ = ["Plan", "PLAN_STATUS"]

#: ``Plan.status`` per target: ``"ok"``, or the first check that refused it, in the order checked.
PLAN_STATUS = ("ok", "invalid input", "tilt", "target beyond bottom stage", "top stage reach",
               "bottom stage reach", "singularity", "depth", "probe", "joint limit",
               "forward-kinematics check")

(_OK, _INVALID, _TILT, _BEYOND, _TOP, _BOTTOM, _SINGULAR, _DEPTH, _PROBE, _LIMIT, _FK) = range(11)


@dataclass(frozen=True)
class Plan:
    """Planned insertions for targets of a leading shape (...). Lengths in mm, angles in rad,
    points in the base frame.

    For one target (``plan`` of a (3,) point) the shape is (): ``joints`` is (8,), the points
    (3,), ``tilt_rad`` and ``depth_mm`` floats, ``status`` and ``reason`` strings.

    Attributes
    ----------
    joints : ndarray, shape (..., 8)
        In :data:`~trusbot.params.JOINT_NAMES` order; NaN where refused.
    target_mm : ndarray, shape (..., 3)
        The targets as asked.
    t1_mm, t2_mm, insertion_point_mm : ndarray, shape (..., 3)
        Stage ends and where the needle crosses the insertion plane; NaN where refused.
    direction : ndarray, shape (..., 3)
        Unit needle axis, into the patient; NaN where refused.
    tilt_rad : float or ndarray, shape (...)
        Angle between the needle and −z; NaN where refused.
    depth_mm : float or ndarray, shape (...)
        Distance from the insertion point to the target, mm, negative when the target lies
        above the insertion plane; NaN where refused.
    status : str or ndarray of str, shape (...)
        ``"ok"``, or the check that refused the target (:data:`PLAN_STATUS`).
    reason : str or ndarray of str (object), shape (...)
        ``""``, or the refusal: which limit, by how much (the message :func:`plan` raises
        for one target).
    notes : tuple of str
        Every change made to the request, explained (e.g. the probe moved from the
        joints an image was taken at).
    refusals : dict of int to TrusbotError
        The exception of each refused target, by flat index: what ``plan(..., strict=True)``
        raises (:meth:`raise_if_refused`), with its numbers (``limit``, ``value``, ``allowed``).
    """

    joints: np.ndarray
    target_mm: np.ndarray
    t1_mm: np.ndarray
    t2_mm: np.ndarray
    insertion_point_mm: np.ndarray
    direction: np.ndarray
    tilt_rad: Any
    depth_mm: Any
    status: Any = "ok"
    reason: Any = ""
    notes: tuple[str, ...] = ()
    #: The exception of each refused target, by flat index (what ``plan(..., strict=True)`` raises).
    refusals: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def shape(self) -> tuple[int, ...]:
        """The targets' leading shape (() for one target).

        Returns
        -------
        tuple of int
            ``joints.shape[:-1]``.
        """
        return self.joints.shape[:-1]

    @property
    def reachable(self) -> Any:
        """Whether each target is planned, bool or ndarray of bool (...).

        Returns
        -------
        bool or ndarray of bool, shape (...)
            ``status == "ok"``.
        """
        return self.status == "ok"

    def __len__(self) -> int:
        if not self.shape:
            raise TypeError("a plan of one target has no len(); its shape is ()")
        return self.shape[0]

    def __getitem__(self, index) -> Plan:
        """The plans of ``index`` into the leading shape (an int of a 1-D batch: one target's Plan)."""
        if not self.shape:
            raise TypeError("a plan of one target cannot be indexed")
        flat = np.arange(math.prod(self.shape)).reshape(self.shape)[index]
        refusals = {i: self.refusals[int(f)] for i, f in enumerate(np.ravel(flat)) if int(f) in self.refusals}
        return Plan(joints=self.joints[index], target_mm=self.target_mm[index], t1_mm=self.t1_mm[index],
                    t2_mm=self.t2_mm[index], insertion_point_mm=self.insertion_point_mm[index],
                    direction=self.direction[index], tilt_rad=_item(self.tilt_rad[index]),
                    depth_mm=_item(self.depth_mm[index]), status=_item(self.status[index]),
                    reason=_item(self.reason[index]), notes=self.notes, refusals=refusals)

    def raise_if_refused(self) -> None:
        """Raise the refusal of the first refused target (C order), as :func:`plan` does with ``strict``."""
        if self.refusals:
            raise self.refusals[min(self.refusals)]

    def to_dict(self) -> dict:
        """JSON-ready form of one plan (DESIGN.md §8 ``plan --json``); a refused one adds status and reason.

        Returns
        -------
        dict
            ``joints`` (name: value, rad and mm), ``target_mm``, ``insertion_point_mm``,
            ``t1_mm``, ``t2_mm``, ``direction`` (lists of 3), ``tilt_deg`` (degrees),
            ``depth_mm``, ``notes``; ``status`` and ``reason`` when refused.

        Raises
        ------
        TrusbotError
            For a batch (shape other than ()): index it first.
        """
        if self.shape:
            raise TrusbotError(f"to_dict() is for one plan; this batch has shape {self.shape}: index it")
        doc = {
            "joints": joints_to_mapping(self.joints),
            "target_mm": self.target_mm.tolist(),
            "insertion_point_mm": self.insertion_point_mm.tolist(),
            "t1_mm": self.t1_mm.tolist(),
            "t2_mm": self.t2_mm.tolist(),
            "direction": self.direction.tolist(),
            "tilt_deg": math.degrees(self.tilt_rad),
            "depth_mm": self.depth_mm,
            "notes": list(self.notes),
        }
        if self.status != "ok":
            doc.update(status=self.status, reason=self.reason)
        return doc


def _item(value):
    """A 0-d array as its Python scalar; anything else unchanged."""
    return value.item() if isinstance(value, np.ndarray) and value.ndim == 0 else value
