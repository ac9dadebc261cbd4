"""Needle planning: targets (and entry points or directions) to all eight joints, batch-first.

The needle line through the target meets the top and bottom stage planes at T1
and T2; each stage's IK (of the calibrated model, when one is given) puts its end
there; the insertion is the distance from T2 to the target; the probe turns so
that the target lies in the sagittal plane and moves so that it lies in the
transverse plane. A calibrated needle driver (its tip off the guide line T1→T2 by
a tilt and an eccentricity, its stroke offset and scaled) is compensated by moving
the guide line until the calibrated tip is on the target and its path has the
requested direction; a calibrated probe by solving its frame for the two planes.
Every limit is checked, and a refusal names the limit and by how much it is broken
(DESIGN.md §9).

:func:`plan` takes targets of shape ``(..., 3)`` and returns one :class:`Plan` of
that leading shape, with a ``status`` and a ``reason`` per target, like Robotics
Toolbox's ``IKSolution``; one target ``(3,)`` is the batch of shape ``()``. Every
check is written once, in :func:`_solve`, as arithmetic on coordinate columns that
are Python floats for one target (a numpy call costs more than a float operation on
three numbers) and arrays for a batch: the same operations in the same order, and
numpy's transcendental functions in both, so one target's plan is bit-equal to its
row of a batch (property-tested). The kinematics it calls (stage IK, probe joints,
singularity margin, joint limits) have one-pose paths bit-equal to their arrays.

A refused target gets NaN joints, its ``status`` and a ``reason`` with the numbers. One
target raises that refusal instead, by default (``strict``): every single-target caller
relies on it (the CLI's exit code 3, the BRP server's refusal, the demo, the closed loop);
a batch never raises for a row.

The forward-kinematics check of DESIGN.md §9 is the IKs' own residuals: each stage
end by its forward kinematics at the IK's joints placed by eq. (4), the tip and the
needle line from them, the target in the image planes of the probe joints — the
terms of :func:`~trusbot.kinematics.robot.robot_fk`, composed without its overhead
(tested equal to it to 1e-9 on perturbed joints).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from .errors import (PlanCheckError, ShapeError, SingularityError, TrusbotError,
                     UnreachableError)
from .kinematics.assembly import _line_plane_floats, line_plane_intersection, needle_axis
from .kinematics.compliance import compliance_of, deflected_stage_fk, deflected_stage_ik
from .kinematics.needle import insertion_for_target, needle_direction, needle_tip
from .kinematics.probe import (_probe_joints_one, probe_joints, sagittal_off_plane, sagittal_to_base,
                               transverse_off_plane, transverse_to_base)
from .kinematics.robot import (_limit_bounds, _limit_code_one, check_joint_limits, joint_limit_codes,
                               joints_to_mapping)
from .kinematics.stage_fk import _errors_of, _fk_floats, _margin_floats, singularity_margin_rad, stage_fk
from .kinematics.stage_ik import _ik_floats, stage_ik
from .params import Calibration, NeedleErrors, ProbeErrors, RobotGeometry

__all__ = ["Plan", "plan", "plan_from_image", "check_plan", "plan_misses", "PLAN_CHECK_TOLERANCE_MM",
           "PLAN_STATUS", "PLAN_CHECKS"]


#: Largest distance, mm, by which the forward kinematics of a plan's joints (same model)
#: may miss the target, the entry point, or the image planes (the IK is exact to ~1e-9 mm).
PLAN_CHECK_TOLERANCE_MM = 1e-3

#: ``Plan.status`` per target: ``"ok"``, or the first check that refused it, in the order checked.
PLAN_STATUS = ("ok", "invalid input", "tilt", "target beyond bottom stage", "top stage reach",
               "bottom stage reach", "singularity", "depth", "probe", "joint limit",
               "forward-kinematics check")

#: What each miss of the forward-kinematics check measures (:func:`plan_misses`), in its order.
PLAN_CHECKS = ("the needle tip misses the target", "T1 is off the planned needle line",
               "T2 is off the planned needle line", "the target is off the sagittal image plane",
               "the target is off the transverse image plane", "the needle line misses the entry point")

(_OK, _INVALID, _TILT, _BEYOND, _TOP, _BOTTOM, _SINGULAR, _DEPTH, _PROBE, _LIMIT, _FK) = range(11)

#: The design model (no errors), shared: building a Calibration checks its five error sets.
_DESIGN = Calibration()

#: Fixed-point steps that move the guide line for a calibrated needle driver (each one
#: shrinks the miss by the square of the needle errors; three reach 1e-10 mm).
_COMPENSATION_ITERATIONS = 20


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
        Distance from the insertion point to the target; NaN where refused.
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
        """The targets' leading shape (() for one target)."""
        return self.joints.shape[:-1]

    @property
    def reachable(self) -> Any:
        """Whether each target is planned, bool or ndarray of bool (...)."""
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
        """JSON-ready form of one plan (DESIGN.md §8 ``plan --json``); a refused one adds status and reason."""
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


# ------------------------------------------------------------------ arithmetic on columns
class _Floats:
    """The column arithmetic of one target, on Python floats, and the kinematics' one-pose paths.

    numpy's ``arccos``/``cos``/``sin`` (not libm's ``math``): they are what the arrays use,
    so a target's plan is bit-equal to its row of a batch. The kinematics are called through
    the float forms their own one-pose paths run (no result objects), :class:`_Arrays` through
    their public array functions.
    """

    batch = False

    @staticmethod
    def where(cond, a, b):
        return a if cond else b

    @staticmethod
    def sqrt(x: float) -> float:
        return math.sqrt(x) if x >= 0.0 else math.nan

    @staticmethod
    def div(a: float, b: float) -> float:
        return a / b if b != 0.0 else math.nan

    @staticmethod
    def arccos(x: float) -> float:
        return float(np.arccos(x))

    @staticmethod
    def cos(x: float) -> float:
        return float(np.cos(x))

    @staticmethod
    def sin(x: float) -> float:
        return float(np.sin(x))

    @staticmethod
    def clip(x: float, lo: float, hi: float) -> float:
        return x if lo <= x <= hi else (lo if x < lo else hi if x > hi else math.nan)

    isfinite = staticmethod(math.isfinite)

    @staticmethod
    def any(c) -> bool:
        return bool(c)

    @staticmethod
    def vector(*xyz) -> np.ndarray:
        return np.array(xyz)

    @staticmethod
    def columns(a: np.ndarray) -> tuple:
        return tuple(a.tolist())

    @staticmethod
    def mark(code, ok, reason: int):
        return reason if code == _OK and not ok else code

    @staticmethod
    def stage_ik(x: float, y: float, sg, errors, comp, current) -> tuple:
        """(θ1, θ2, reachable, Δ) of one stage end: stage_ik's own one-point path."""
        if comp is None:
            near = None if current is None else tuple(current.tolist())
            th1, th2, ok, _, delta = _ik_floats(x, y, errors, sg, "auto", near)
            return th1, th2, ok, delta
        sol = deflected_stage_ik(np.array([x, y]), sg, errors, comp, strict=False, current=current)
        return (*sol.joints.tolist(), bool(sol.reachable), float(sol.delta_rad))

    @staticmethod
    def margin(sol: tuple, sg, errors) -> float:
        return _margin_floats(sol[0], sol[1], errors, sg)

    @staticmethod
    def line_plane(p1: tuple, p2: tuple, z_mm: float) -> tuple:
        """line_plane_intersection's own one-line path."""
        return _line_plane_floats(p1, p2, z_mm)

    @staticmethod
    def limit_code(q: np.ndarray, geometry: RobotGeometry) -> int:
        """joint_limit_codes' own one-pose path."""
        bounds = _limit_bounds(geometry)
        return _limit_code_one(q.tolist(), bounds[3], bounds[4])

    @staticmethod
    def probe_joints(t: np.ndarray, probe, errors) -> tuple:
        """(rotation, translation, code) of one target: probe_joints' own one-target path."""
        if errors is None:
            x, y, z = t.tolist()
            return _probe_joints_one(x, y, z, probe)
        j = probe_joints(t, probe, errors, strict=False)
        return float(j.rotation_rad), float(j.translation_mm), int(j.code)

    @staticmethod
    def stage_fk(joints: np.ndarray, sg, errors, comp) -> tuple:
        if comp is None:
            th1, th2 = joints.tolist()
            return _fk_floats(th1, th2, _errors_of(errors), sg)
        return tuple(deflected_stage_fk(joints, sg, errors, comp).tolist())


class _Arrays:
    """The column arithmetic of a batch: numpy arrays (n,)."""

    batch = True
    where = staticmethod(np.where)
    sqrt = staticmethod(np.sqrt)
    div = staticmethod(np.divide)
    arccos = staticmethod(np.arccos)
    cos = staticmethod(np.cos)
    sin = staticmethod(np.sin)
    clip = staticmethod(np.clip)
    isfinite = staticmethod(np.isfinite)
    any = staticmethod(np.any)

    @staticmethod
    def vector(*xyz) -> np.ndarray:
        return np.stack(np.broadcast_arrays(*xyz), axis=-1)

    @staticmethod
    def columns(a: np.ndarray) -> tuple:
        return tuple(a[..., j] for j in range(a.shape[-1]))

    @staticmethod
    def mark(code, ok, reason: int):
        return np.where((code == _OK) & ~np.asarray(ok, dtype=bool), reason, code)

    @staticmethod
    def stage_ik(x, y, sg, errors, comp, current) -> tuple:
        """(θ1, θ2, reachable, Δ) columns of the stage ends (x, y)."""
        aim = np.stack(np.broadcast_arrays(x, y), axis=-1)
        if comp is None:
            sol = stage_ik(aim, sg, errors, strict=False, current=current)
        else:
            sol = deflected_stage_ik(aim, sg, errors, comp, strict=False, current=current)
        return sol.joints[:, 0], sol.joints[:, 1], sol.reachable, sol.delta_rad

    @staticmethod
    def margin(sol: tuple, sg, errors):
        return singularity_margin_rad(np.stack(sol[:2], axis=-1), sg, errors)

    @staticmethod
    def line_plane(p1: tuple, p2: tuple, z_mm: float) -> tuple:
        ins = line_plane_intersection(np.stack(np.broadcast_arrays(*p1), -1), np.stack(np.broadcast_arrays(*p2), -1),
                                      z_mm)
        return ins[..., 0], ins[..., 1], ins[..., 2]

    @staticmethod
    def limit_code(q: np.ndarray, geometry: RobotGeometry) -> np.ndarray:
        return joint_limit_codes(q, geometry)

    @staticmethod
    def probe_joints(t: np.ndarray, probe, errors) -> tuple:
        j = probe_joints(t, probe, errors, strict=False)
        return j.rotation_rad, j.translation_mm, j.code

    @staticmethod
    def stage_fk(joints: np.ndarray, sg, errors, comp) -> tuple:
        xy = stage_fk(joints, sg, errors) if comp is None else deflected_stage_fk(joints, sg, errors, comp)
        return xy[..., 0], xy[..., 1]


def _norm(ops, x, y, z):
    return ops.sqrt(x * x + y * y + z * z)


def _off_line(ops, p, through, u):
    """Distance of point p from the line through ``through`` along the unit ``u`` (columns)."""
    rx, ry, rz = p[0] - through[0], p[1] - through[1], p[2] - through[2]
    along = rx * u[0] + ry * u[1] + rz * u[2]
    return _norm(ops, rx - along * u[0], ry - along * u[1], rz - along * u[2])


# ------------------------------------------------------------------ what a (geometry, calibration) fixes
@dataclass(frozen=True)
class _Setup:
    """The constants of planning with one geometry and calibration (kept on the calibration)."""

    geometry: RobotGeometry
    calibration: Calibration
    z1: float                     # the stage planes with their assembly offsets, mm
    z2: float
    top_offset: tuple[float, float]
    bottom_offset: tuple[float, float]
    max_tilt: float               # rad, with its 1e-12 tolerance
    stroke: tuple[float, float]   # needle insertion limits, mm
    needle: NeedleErrors | None   # None: the design driver (tip = T2 + u·s)
    probe_errors: ProbeErrors | None
    compliance: tuple             # (top, bottom) StageCompliance or None
    #: per stage (top, bottom): (name, StageGeometry, StageErrors, StageCompliance or None,
    #: (δx, δy) offset, plane z, its joints' slice of the eight)
    stages: tuple = ()


def _setup(geometry: RobotGeometry, cal: Calibration) -> _Setup:
    cached = cal.__dict__.get("_plan_setup")
    if cached is not None and cached.geometry is geometry:
        return cached
    off = cal.assembly
    setup = _Setup(geometry=geometry, calibration=cal, z1=geometry.z_t_mm + off.dz_t, z2=geometry.z_b_mm + off.dz_b,
                   top_offset=(off.dx_t, off.dy_t), bottom_offset=(off.dx_b, off.dy_b),
                   max_tilt=geometry.max_tilt_rad + 1e-12, stroke=geometry.needle.insertion_limits_mm,
                   needle=None if cal.needle.is_zero() else cal.needle,
                   probe_errors=None if cal.probe.is_zero() else cal.probe,
                   compliance=(compliance_of(cal, "top"), compliance_of(cal, "bottom")))
    setup = dataclasses.replace(setup, stages=tuple(
        (name, geometry.stage(name), cal.stage(name), comp, offset, z, joints)
        for name, comp, offset, z, joints in (("top", setup.compliance[0], setup.top_offset, setup.z1, slice(2, 4)),
                                              ("bottom", setup.compliance[1], setup.bottom_offset, setup.z2,
                                               slice(4, 6)))))
    object.__setattr__(cal, "_plan_setup", setup)
    return setup


# ------------------------------------------------------------------ the planner
def _solve(ops, t, entry, direction, current, s: _Setup, rotation: float) -> dict:
    """Plan every target: the checks in order, each once; columns of floats or arrays.

    ``t`` is the targets' array ((3,) or (n, 3)); ``entry``/``direction`` the same shape
    or None; ``current`` (8,) / (n, 8) or None. Returns the columns the Plan and the
    refusal messages are made of; ``code`` indexes :data:`PLAN_STATUS`. For one target
    it returns as soon as a check refuses it.
    """
    g = s.geometry
    tx, ty, tz = ops.columns(t)
    out: dict = {"t": (tx, ty, tz)}
    code = ops.mark(_OK, ops.isfinite(tx) & ops.isfinite(ty) & ops.isfinite(tz), _INVALID)
    if entry is not None:
        ex, ey, ez = ops.columns(entry)
        dx, dy, dz = tx - ex, ty - ey, tz - ez
        n = _norm(ops, dx, dy, dz)
        ok = ops.isfinite(ex) & ops.isfinite(ey) & ops.isfinite(ez) & (dz < 0) & (n >= 1e-9)
    elif direction is not None:
        dx, dy, dz = ops.columns(direction)
        n = _norm(ops, dx, dy, dz)
        ok = ops.isfinite(dx) & ops.isfinite(dy) & ops.isfinite(dz) & (dz < 0)
    else:
        dx, dy, dz, n, ok = 0.0, 0.0, -1.0, 1.0, True
    code = out["code"] = ops.mark(code, ok, _INVALID)
    if not ops.any(code == _OK):
        return out
    ux, uy, uz = ops.div(dx, n), ops.div(dy, n), ops.div(dz, n)
    tilt = ops.arccos(ops.clip(-uz, -1.0, 1.0))
    code = ops.mark(code, tilt <= s.max_tilt, _TILT)
    code = out["code"] = ops.mark(code, tz < s.z2, _BEYOND)
    out.update(u=(ux, uy, uz), tilt=tilt)
    if not ops.any(code == _OK):
        return out

    if s.needle is None:
        w1, w2 = s.z1 - tz, s.z2 - tz
        t1 = (tx + ux * w1 / uz, ty + uy * w1 / uz, tz + uz * w1 / uz)
        t2 = (tx + ux * w2 / uz, ty + uy * w2 / uz, tz + uz * w2 / uz)
        insertion = _norm(ops, tx - t2[0], ty - t2[1], tz - t2[2])
    else:
        t1, t2, insertion = _compensate(ops, t, ops.vector(ux, uy, uz), s, rotation)
    out.update(t1=t1, t2=t2, insertion=insertion)

    # the joints whose deflected stage ends (the load's compliance, when calibrated) reach T1, T2
    stages, margins = [], []
    for (_, sg, errors, comp, (ox, oy), _, joints), end in zip(s.stages, (t1, t2)):
        near = None if current is None else current[..., joints]
        sol = ops.stage_ik(end[0] - ox, end[1] - oy, sg, errors, comp, near)
        stages.append(sol)
        margins.append(ops.margin(sol, sg, errors))
    top, bottom = stages
    code = ops.mark(code, top[2], _TOP)
    code = ops.mark(code, bottom[2], _BOTTOM)
    for margin in margins:
        code = ops.mark(code, margin >= g.min_singularity_margin_rad, _SINGULAR)
    lo, hi = s.stroke
    code = out["code"] = ops.mark(code, (insertion >= lo) & (insertion <= hi), _DEPTH)
    out.update(aims=((t1[0] - s.top_offset[0], t1[1] - s.top_offset[1]),
                     (t2[0] - s.bottom_offset[0], t2[1] - s.bottom_offset[1])),
               deltas=(top[3], bottom[3]), margins=margins)
    if not ops.any(code == _OK):
        return out

    rot, trans, probe_code = ops.probe_joints(t, g.probe, s.probe_errors)
    code = ops.mark(code, probe_code == 0, _PROBE)
    if ops.batch:
        n = t.shape[0]
        q = np.column_stack([np.broadcast_to(v, (n,)) for v in (rot, trans, *top[:2], *bottom[:2], rotation,
                                                                 insertion)])
    else:
        q = np.array([rot, trans, top[0], top[1], bottom[0], bottom[1], rotation, insertion])
    code = out["code"] = ops.mark(code, ops.limit_code(q, g) == 0, _LIMIT)
    out.update(q=q)
    if not ops.any(code == _OK):
        return out

    misses = _misses(ops, q, out, entry, s)
    ok = True
    for miss in misses:
        ok = ok & (miss <= PLAN_CHECK_TOLERANCE_MM)  # NaN fails too
    code = out["code"] = ops.mark(code, ok, _FK)
    out.update(misses=misses)

    # where the needle itself (the line through the target along d) crosses the skin
    if s.needle is None:
        ix, iy, iz = ops.line_plane(t1, t2, g.insertion_plane_z_mm)
    else:
        ix, iy, iz = ops.line_plane((tx, ty, tz), (tx - ux, ty - uy, tz - uz), g.insertion_plane_z_mm)
    out.update(ins=(ix, iy, iz),
               depth=_norm(ops, tx - ix, ty - iy, tz - iz) * ops.where(tz < iz, 1.0, -1.0))
    return out


def _value(ops, a):
    """A kinematics result as a column: a float (bool) for one target, the array for a batch."""
    return a if ops.batch else a.item()


def _compensate(ops, t: np.ndarray, d: np.ndarray, s: _Setup, rotation: float) -> tuple:
    """T1, T2 (columns) and the insertion of a calibrated needle driver: the guide line moved
    until the calibrated tip is on the target and its path along ``d``, each target on its own."""
    needle = s.needle
    aim, guide = t, d
    t1 = t2 = np.full(np.shape(t), np.nan)
    insertion = np.full(np.shape(t)[:-1], np.nan)
    active = np.ones(np.shape(t)[:-1], dtype=bool)
    with np.errstate(invalid="ignore", divide="ignore"):
        for _ in range(_COMPENSATION_ITERATIONS):
            new_t1 = aim + guide * ((s.z1 - aim[..., 2]) / guide[..., 2])[..., None]
            new_t2 = aim + guide * ((s.z2 - aim[..., 2]) / guide[..., 2])[..., None]
            ins, miss = insertion_for_target(new_t1, new_t2, t, rotation, needle)
            path = needle_direction(needle_axis(new_t1, new_t2), needle)
            keep = active[..., None]
            t1, t2 = np.where(keep, new_t1, t1), np.where(keep, new_t2, t2)
            insertion = np.where(active, ins, insertion)
            done = ((np.sqrt(np.sum(miss * miss, axis=-1)) < 1e-10)
                    & (np.sqrt(np.sum((path - d) ** 2, axis=-1)) < 1e-12))
            active = active & ~done
            if not active.any():
                break
            # the tip misses by `miss` and its path turns from `d`: move the guide line by both
            # (each step removes all but second-order terms)
            keep = active[..., None]
            aim = np.where(keep, aim - miss, aim)
            new_guide = guide + (d - path)
            guide = np.where(keep, new_guide / np.sqrt(np.sum(new_guide * new_guide, axis=-1))[..., None], guide)
    return ops.columns(t1), ops.columns(t2), _value(ops, insertion)


def _misses(ops, q: np.ndarray, cols: dict, entry, s: _Setup) -> list:
    """The forward-kinematics check's misses (:data:`PLAN_CHECKS`), mm, as columns.

    The stage ends by forward kinematics of the joints (eq. 4, the stage IKs' residuals),
    the tip and the needle line from them, the target in the image planes of the probe joints.
    """
    g = s.geometry
    t, t1, t2 = cols["t"], cols["t1"], cols["t2"]
    # eq. (4): each stage end by its (deflected) FK at the joints, in its plane, plus its offset
    ends = []
    for _, sg, errors, comp, (ox, oy), z, joints in s.stages:
        x, y = ops.stage_fk(q[..., joints], sg, errors, comp)
        ends.append((x + ox, y + oy, z))
    f1, f2 = ends
    wx, wy, wz = f2[0] - f1[0], f2[1] - f1[1], f2[2] - f1[2]
    length = _norm(ops, wx, wy, wz)
    u = (ops.div(wx, length), ops.div(wy, length), ops.div(wz, length))
    insertion = q[..., 7] if ops.batch else q[7].item()
    if s.needle is None:
        tip, path = (f2[0] + u[0] * insertion, f2[1] + u[1] * insertion, f2[2] + u[2] * insertion), u
    else:
        tip_v = needle_tip(ops.vector(*f1), ops.vector(*f2), q[..., 7], q[..., 6], s.needle)
        path_v = needle_direction(ops.vector(*u), s.needle)
        tip, path = ops.columns(tip_v), ops.columns(path_v)
    rot, trans = (q[..., 0], q[..., 1]) if ops.batch else (q[0].item(), q[1].item())
    if s.probe_errors is None:
        # the design probe (DESIGN §3): e_a = (cos α, sin α, 0) through the axis; the tip at tip_z − s
        p = g.probe
        c, sn = ops.cos(rot), ops.sin(rot)
        off_sagittal = (t[0] - p.axis_xy_mm[0]) * c + (t[1] - p.axis_xy_mm[1]) * sn
        off_transverse = t[2] - (p.tip_z_mm - trans) - p.transverse_offset_mm
    else:
        target = ops.vector(*t)
        off_sagittal = _value(ops, sagittal_off_plane(target, rot, trans, g.probe, errors=s.probe_errors))
        off_transverse = _value(ops, transverse_off_plane(target, rot, trans, g.probe, errors=s.probe_errors))
    misses = [_norm(ops, tip[0] - t[0], tip[1] - t[1], tip[2] - t[2]), _off_line(ops, t1, f2, u),
              _norm(ops, f2[0] - t2[0], f2[1] - t2[1], f2[2] - t2[2]), abs(off_sagittal), abs(off_transverse)]
    if entry is not None:
        e = ops.columns(entry)
        misses.append(_off_line(ops, e, tip, path))
    return misses


# ------------------------------------------------------------------ refusals, with their numbers
def _xyz(values) -> list[float]:
    return [float(v) for v in values]


def _refusal(code: int, row: dict, s: _Setup, current, needle_rotation_rad: float) -> TrusbotError:
    """The exception of one refused target, from its row of :func:`_solve`'s columns."""
    g = s.geometry
    t = _xyz(row["t"])
    if code == _INVALID:
        entry, direction = row.get("entry"), row.get("direction") or []
        if not all(map(math.isfinite, t)):
            return TrusbotError(f"target must be three finite numbers (x, y, z in mm), got {t}")
        if entry is not None:
            if not all(map(math.isfinite, entry)):
                return TrusbotError(f"entry must be three finite numbers (x, y, z in mm), got {entry}")
            return TrusbotError(f"entry {entry} must lie above the target {t} (larger z), "
                                "since the needle advances towards −z")
        if not all(map(math.isfinite, direction)):
            return TrusbotError(f"direction must be three finite numbers (x, y, z), got {direction}")
        return TrusbotError(f"direction {direction} must point into the patient (negative z)")
    if code == _TILT:
        tilt = float(row["tilt"])
        return UnreachableError(
            f"needle tilt {math.degrees(tilt):.3f}° exceeds the {math.degrees(g.max_tilt_rad):.1f}° "
            f"limit by {math.degrees(tilt - g.max_tilt_rad):.3f}°",
            limit="tilt", value=math.degrees(tilt), allowed=math.degrees(g.max_tilt_rad))
    if code == _BEYOND:
        return UnreachableError(
            f"target z = {t[2]:.3f} mm is not beyond the bottom stage (z = {s.z2:.3f} mm) "
            f"by {t[2] - s.z2:.3f} mm: the needle can only reach below it",
            limit="target beyond bottom stage", value=t[2], allowed=s.z2)
    if code in (_TOP, _BOTTOM):
        name = "top" if code == _TOP else "bottom"
        aim = np.asarray(row["aims"][0 if code == _TOP else 1], float)
        joints = slice(2, 4) if code == _TOP else slice(4, 6)
        try:  # the stage IK's own refusal, with its reach and by how much it is missed
            deflected_stage_ik(aim, g.stage(name), s.calibration.stage(name), s.compliance[code - _TOP],
                               current=None if current is None else current[joints], stage_name=f"{name} stage")
        except UnreachableError as exc:
            return exc
        return UnreachableError(f"{name} stage target {aim.tolist()} mm is out of reach", limit=f"{name} stage reach")
    if code == _SINGULAR:
        margins = [float(m) for m in row["margins"]]
        i = 0 if not margins[0] >= g.min_singularity_margin_rad else 1
        name, delta = ("top", "bottom")[i], row["deltas"][i]
        need = g.min_singularity_margin_rad
        return SingularityError(
            f"{name} stage pose Δ = {math.degrees(float(delta)):.2f}° is {math.degrees(margins[i]):.2f}° "
            "from this calibration's singular Δ; at least "
            f"{math.degrees(need):.1f}° is required: short by {math.degrees(need - margins[i]):.2f}°",
            limit="singularity", value=math.degrees(margins[i]), allowed=math.degrees(need))
    if code == _DEPTH:
        insertion = float(row["insertion"])
        lo, hi = s.stroke
        allowed = hi if insertion > hi else lo
        return UnreachableError(
            f"target needs a needle insertion of {insertion:.3f} mm beyond T2; the stroke is "
            f"[{lo:.1f}, {hi:.1f}] mm: beyond by {abs(insertion - allowed):.3f} mm",
            limit="depth", value=insertion, allowed=allowed)
    if code == _PROBE:
        try:
            probe_joints(np.array(t), g.probe, s.probe_errors)
        except TrusbotError as exc:
            return exc
    if code == _LIMIT:
        try:
            check_joint_limits(row["q"], g)
        except TrusbotError as exc:
            return exc
    if code == _FK:
        for what, miss in zip(PLAN_CHECKS, row["misses"]):
            miss = float(miss)
            if not miss <= PLAN_CHECK_TOLERANCE_MM:
                return PlanCheckError(
                    f"plan refused by its forward-kinematics check: {what} by {miss:.6g} mm "
                    f"(tolerance {PLAN_CHECK_TOLERANCE_MM:g} mm) with the same model; the calibration or "
                    "geometry is inconsistent", limit="forward-kinematics check", value=miss,
                    allowed=PLAN_CHECK_TOLERANCE_MM)
    return UnreachableError(f"target {t} refused by the {PLAN_STATUS[code]} check", limit=PLAN_STATUS[code])


def _pick(value, i: int):
    """Row ``i`` of one of :func:`_solve`'s columns (a tuple or list of them, an array, a constant)."""
    if isinstance(value, tuple):
        return tuple(_pick(x, i) for x in value)
    if isinstance(value, list):
        return [_pick(x, i) for x in value]
    if isinstance(value, np.ndarray) and value.ndim >= 1:
        return value[i]
    return value


class _Row(dict):
    """Row ``i`` of a batch's columns (what :func:`_refusal` reads), each column picked when first read."""

    def __init__(self, cols: dict, i: int) -> None:
        super().__init__()
        self.cols, self.i = cols, i

    def __missing__(self, key):
        value = self[key] = _pick(self.cols[key], self.i)
        return value

    def get(self, key, default=None):
        return self[key] if key in self or key in self.cols else default


# ------------------------------------------------------------------ the public planner
def _points(value, name: str) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TrusbotError(f"{name} must be numbers (x, y, z in mm), got {value!r}") from None
    if a.ndim == 0 or a.shape[-1] != 3:
        name = name + "s" if name == "target" and a.ndim > 1 else name
        raise ShapeError(f"{name} must have shape (3,) or (..., 3) (x, y, z in mm), got shape {a.shape}")
    return a


def plan(targets, *, entry=None, direction=None, geometry: RobotGeometry = RobotGeometry(),
         calibration: Calibration | None = None, current: np.ndarray | None = None,
         needle_rotation_rad: float = 0.0, strict: bool | None = None) -> Plan:
    """Plan the eight joints that put the needle tip on each target.

    Parameters
    ----------
    targets : array_like, shape (3,) or (..., 3), mm
        Targets in the base frame.
    entry : array_like, shape (3,) or (..., 3), mm, optional
        Points the needle must pass through (above the targets), broadcast against them.
    direction : array_like, shape (3,) or (..., 3), optional
        Needle directions into the patient; default −z. Not with ``entry``.
    geometry : RobotGeometry
    calibration : Calibration, optional
        Identified errors; planning then inverts the modified model, and keeps each
        stage at least ``geometry.min_singularity_margin_rad`` from the singular Δ those
        errors imply.
    current : array_like, shape (8,) or (..., 8), optional
        Present joints: each stage takes the IK branch nearest to them.
    needle_rotation_rad : float
        Bevel angle to command, rad.
    strict : bool, optional
        Raise the refusal of the first refused target (C order) instead of returning it.
        Default (None): strict for one target of shape (3,) — the call every caller of a
        single plan relies on — and not for a batch, whose refused targets get NaN joints,
        their ``status`` and ``reason`` and never raise.

    Returns
    -------
    Plan
        Of the targets' leading shape (broadcast with ``entry``/``direction``/``current``);
        shape () for one target.

    Raises
    ------
    UnreachableError
        (When strict.) Tilt above ``geometry.max_tilt_rad``, a stage out of reach, the
        target not beyond the bottom stage, the depth beyond the needle stroke, or a probe
        joint out of its limits (:class:`~trusbot.errors.JointLimitError`), or a stage too
        near its singular Δ (:class:`~trusbot.errors.SingularityError`), or joints that
        fail the forward-kinematics check (:class:`~trusbot.errors.PlanCheckError`).
    TrusbotError
        (When strict.) A non-finite target, entry or direction, an entry point not above
        the target or a direction not into the patient. Always: malformed shapes, or both
        ``entry`` and ``direction``.

    Examples
    --------
    >>> p = plan([5.0, 3.0, -200.0])
    >>> round(p.depth_mm, 6), round(p.to_dict()["joints"]["needle_insertion_mm"], 6)
    (60.0, 70.0)
    >>> b = plan([[5.0, 3.0, -200.0], [0.0, 0.0, -100.0]])
    >>> b.status.tolist(), b.reachable.tolist()
    (['ok', 'target beyond bottom stage'], [True, False])
    """
    if entry is not None and direction is not None:
        raise TrusbotError("give an entry point or a direction, not both")
    t = _points(targets, "target")
    extra = None
    if entry is not None:
        extra = _points(entry, "entry")
    elif direction is not None:
        extra = _points(direction, "direction")
    cur = None if current is None else np.asarray(current, dtype=float)
    if cur is not None and (cur.ndim == 0 or cur.shape[-1] != 8):
        raise ShapeError(f"current joints must have shape (8,) or (..., 8), got shape {cur.shape}")
    try:
        shape = () if t.ndim == 1 and (extra is None or extra.ndim == 1) and (cur is None or cur.ndim == 1) else \
            np.broadcast_shapes(t.shape[:-1], () if extra is None else extra.shape[:-1],
                                () if cur is None else cur.shape[:-1])
    except ValueError:
        raise ShapeError(f"targets {t.shape}, {'entry' if entry is not None else 'direction'} "
                         f"{None if extra is None else extra.shape} and current "
                         f"{None if cur is None else cur.shape} do not broadcast together") from None
    s = _setup(geometry, calibration or _DESIGN)
    rotation = float(needle_rotation_rad)
    if shape == ():
        cols = _solve(_Floats, t, extra if entry is not None else None, extra if direction is not None else None,
                      cur, s, rotation)
        result = _one_plan(cols, t, s, cur, rotation, entry, direction)
        if (strict is None or strict) and result.refusals:
            raise result.refusals[0]
        return result
    n = math.prod(shape)
    flat_t = np.broadcast_to(t, shape + (3,)).reshape(n, 3)
    flat_extra = None if extra is None else np.broadcast_to(extra, shape + (3,)).reshape(n, 3)
    flat_cur = None if cur is None else np.broadcast_to(cur, shape + (8,)).reshape(n, 8)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        cols = _solve(_Arrays, flat_t, flat_extra if entry is not None else None,
                      flat_extra if direction is not None else None, flat_cur, s, rotation)
    result = _batch_plan(cols, flat_t, shape, s, flat_cur, rotation, entry, direction, flat_extra)
    if strict:
        result.raise_if_refused()
    return result


def _one_plan(cols: dict, t: np.ndarray, s: _Setup, cur, rotation: float, entry, direction) -> Plan:
    """The Plan of one target from its float columns."""
    code = cols["code"]
    if code != _OK:
        row = dict(cols)
        if entry is not None:
            row["entry"] = _xyz(np.asarray(entry, float))
        if direction is not None:
            row["direction"] = _xyz(np.asarray(direction, float))
        error = _refusal(code, row, s, cur, rotation)
        nan3 = np.full(3, np.nan)
        return Plan(joints=np.full(8, np.nan), target_mm=t.copy(), t1_mm=nan3, t2_mm=nan3.copy(),
                    insertion_point_mm=nan3.copy(), direction=nan3.copy(), tilt_rad=math.nan, depth_mm=math.nan,
                    status=PLAN_STATUS[code], reason=str(error), refusals={0: error})
    t1, t2, ins, u = np.array([cols["t1"], cols["t2"], cols["ins"], cols["u"]])  # one array: four rows
    return Plan(joints=cols["q"], target_mm=t.copy(), t1_mm=t1, t2_mm=t2, insertion_point_mm=ins, direction=u,
                tilt_rad=cols["tilt"], depth_mm=cols["depth"])


def _batch_plan(cols: dict, t: np.ndarray, shape: tuple, s: _Setup, cur, rotation: float, entry, direction,
                extra) -> Plan:
    """The Plan of a batch from its array columns: NaN and a refusal in every refused row."""
    n = t.shape[0]
    code = np.broadcast_to(cols["code"], (n,))
    ok = code == _OK

    def field_of(name, width):
        if name not in cols:
            return np.full((n, width) if width else (n,), np.nan)
        v = cols[name]
        a = np.stack(np.broadcast_arrays(*v), axis=-1) if isinstance(v, tuple) else np.array(v, dtype=float)
        a = np.broadcast_to(a, (n, width) if width else (n,)).copy()
        a[~ok] = np.nan
        return a

    q = cols["q"].copy() if "q" in cols else np.full((n, 8), np.nan)
    q[~ok] = np.nan
    status = np.asarray(PLAN_STATUS, dtype=object)[code]
    reason = np.full(n, "", dtype=object)
    refusals: dict[int, TrusbotError] = {}
    for i in np.flatnonzero(~ok):
        row = _Row(cols, int(i))
        if entry is not None:
            row["entry"] = _xyz(extra[i])
        if direction is not None:
            row["direction"] = _xyz(extra[i])
        refusals[int(i)] = error = _refusal(int(code[i]), row, s, None if cur is None else cur[i], rotation)
        reason[i] = str(error)
    return Plan(joints=q.reshape(shape + (8,)), target_mm=np.array(t).reshape(shape + (3,)),
                t1_mm=field_of("t1", 3).reshape(shape + (3,)), t2_mm=field_of("t2", 3).reshape(shape + (3,)),
                insertion_point_mm=field_of("ins", 3).reshape(shape + (3,)),
                direction=field_of("u", 3).reshape(shape + (3,)), tilt_rad=field_of("tilt", 0).reshape(shape),
                depth_mm=field_of("depth", 0).reshape(shape), status=status.reshape(shape),
                reason=reason.reshape(shape), refusals=refusals)


# ------------------------------------------------------------------ checking a given plan
def plan_misses(result: Plan, geometry: RobotGeometry = RobotGeometry(), calibration: Calibration | None = None,
                *, entry=None) -> np.ndarray:
    """The forward-kinematics check's misses of a plan's joints (same model), batch-first.

    Parameters
    ----------
    result : Plan
        Of any shape (...); its ``joints``, ``target_mm``, ``t1_mm``, ``t2_mm`` are checked.
    geometry : RobotGeometry
    calibration : Calibration, optional
    entry : array_like, shape (3,) or (..., 3), mm, optional
        A point the needle's own line must pass through.

    Returns
    -------
    ndarray, shape (..., 5) or (..., 6) with ``entry``, mm
        In :data:`PLAN_CHECKS` order: the tip from the target, T1 from the needle line,
        T2 from the planned T2, the target from the sagittal and transverse planes, the
        entry point from the needle's line.
    """
    s = _setup(geometry, calibration or _DESIGN)
    q = np.asarray(result.joints, float)
    shape = q.shape[:-1]

    def flat(a, w: int) -> np.ndarray:
        return np.broadcast_to(np.asarray(a, float), shape + (w,)).reshape(-1, w)

    e = None if entry is None else np.asarray(entry, float)
    if shape == () and (e is None or e.shape == (3,)):  # one plan: the float columns plan() checks it with
        cols = {k: tuple(np.asarray(getattr(result, name), float).tolist())
                for k, name in (("t", "target_mm"), ("t1", "t1_mm"), ("t2", "t2_mm"))}
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            return np.array(_misses(_Floats, q, cols, e, s))
    cols = {"t": tuple(flat(result.target_mm, 3).T), "t1": tuple(flat(result.t1_mm, 3).T),
            "t2": tuple(flat(result.t2_mm, 3).T)}
    with np.errstate(invalid="ignore", divide="ignore"):
        misses = _misses(_Arrays, q.reshape(-1, 8), cols, None if e is None else flat(e, 3), s)
    return np.stack(misses, axis=-1).reshape(shape + (len(misses),))


def check_plan(result: Plan, geometry: RobotGeometry = RobotGeometry(), calibration: Calibration | None = None,
               *, entry=None, tolerance_mm: float = PLAN_CHECK_TOLERANCE_MM) -> None:
    """Check a plan by forward kinematics of the same model (DESIGN.md §9).

    The joints' needle tip must be on the target, their guide line through T1, T2,
    the needle's own line through the entry point (when given), and the target in
    both TRUS image planes, each within ``tolerance_mm`` (:func:`plan_misses`).
    :func:`plan` makes the same check before it returns.

    Parameters
    ----------
    result : Plan
        Of any shape; every reachable target is checked.
    geometry : RobotGeometry
    calibration : Calibration, optional
    entry : array_like, shape (3,) or (..., 3), mm, optional
    tolerance_mm : float

    Raises
    ------
    PlanCheckError
        Naming what is missed and by how much (the first failing target in C order).
    """
    misses = plan_misses(result, geometry, calibration, entry=entry)
    reachable = np.asarray(result.reachable)
    flat = misses.reshape(-1, misses.shape[-1])
    for i, row in enumerate(flat):
        if not reachable.reshape(-1)[i]:
            continue
        for what, miss in zip(PLAN_CHECKS, row):
            if not miss <= tolerance_mm:  # NaN fails too
                raise PlanCheckError(
                    f"plan refused by its forward-kinematics check: {what} by {miss:.6g} mm "
                    f"(tolerance {tolerance_mm:g} mm) with the same model; the calibration or "
                    "geometry is inconsistent", limit="forward-kinematics check", value=float(miss),
                    allowed=tolerance_mm)


def _probe_errors(kwargs: dict):
    calibration = kwargs.get("calibration")
    return None if calibration is None else calibration.probe


def plan_from_image(point_mm, plane: Literal["sagittal", "transverse"], probe_rotation_rad: float,
                    probe_translation_mm: float, **kwargs) -> Plan:
    """Plan from a TRUS image point taken at the given probe joints.

    Parameters
    ----------
    point_mm : (float, float)
        (u, v) in the sagittal image or (a, b) in the transverse image, mm.
    plane : {"sagittal", "transverse"}
    probe_rotation_rad, probe_translation_mm : float
        Probe joints when the image was taken.
    **kwargs
        Passed to :func:`plan` (entry, direction, geometry, calibration, current).

    Returns
    -------
    Plan
        Of shape (), with a note for each probe joint it moves.
    """
    geometry = kwargs.get("geometry", RobotGeometry())
    pt = np.asarray(point_mm, float).reshape(-1)
    if pt.shape != (2,) or not np.all(np.isfinite(pt)):
        raise TrusbotError(f"image point must be two finite numbers in mm, got {point_mm!r}")
    if plane == "sagittal":
        target = sagittal_to_base(pt, probe_rotation_rad, probe_translation_mm, geometry.probe,
                                  errors=_probe_errors(kwargs))
    elif plane == "transverse":
        target = transverse_to_base(pt, probe_rotation_rad, probe_translation_mm, geometry.probe,
                                    errors=_probe_errors(kwargs))
    else:
        raise TrusbotError(f"plane must be 'sagittal' or 'transverse', not {plane!r}")
    result = plan(target, **kwargs)
    notes = []
    rotation, translation = float(result.joints[0]), float(result.joints[1])
    if abs(translation - probe_translation_mm) > 1e-9:
        notes.append(f"probe_translation_mm: the image was taken at {probe_translation_mm:.3f} mm; the plan "
                     f"moves the probe to {translation:.3f} mm so that the target lies in the transverse "
                     "image plane")
    if abs(rotation - probe_rotation_rad) > 1e-9:
        notes.append(f"probe_rotation_rad: the image was taken at {math.degrees(probe_rotation_rad):.3f}°; "
                     f"the plan turns the probe to {math.degrees(rotation):.3f}° so that the target lies "
                     "in the sagittal image plane")
    return dataclasses.replace(result, notes=result.notes + tuple(notes))
