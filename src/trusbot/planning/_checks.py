"""The planner's checks, each written once for one target or a batch (:mod:`trusbot.planning._columns`).

:func:`_solve` runs them in order (input, tilt, the target beyond the bottom stage, the two
stages' reach and singularity margin, the needle stroke, the probe joints, the joint limits,
the forward-kinematics check) and returns the columns a :class:`~trusbot.planning.Plan` and
its refusals are made of.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..kinematics.assembly import needle_axis
from ..kinematics.compliance import compliance_of
from ..kinematics.needle import insertion_for_target, needle_direction, needle_tip
from ..kinematics.probe import sagittal_off_plane, transverse_off_plane
from ..params import Calibration, NeedleErrors, ProbeErrors, RobotGeometry
from ._columns import _norm, _off_line
from .result import (_BEYOND, _BOTTOM, _DEPTH, _FK, _INVALID, _LIMIT, _OK, _PROBE, _SINGULAR, _TILT,
                     _TOP)

__all__ = ["PLAN_CHECK_TOLERANCE_MM", "PLAN_CHECKS"]

#: Largest distance, mm, by which the forward kinematics of a plan's joints (same model)
#: may miss the target, the entry point, or the image planes (the IK is exact to ~1e-9 mm).
PLAN_CHECK_TOLERANCE_MM = 1e-3

#: What each miss of the forward-kinematics check measures (:func:`plan_misses`), in its order.
PLAN_CHECKS = ("the needle tip misses the target", "T1 is off the planned needle line",
               "T2 is off the planned needle line", "the target is off the sagittal image plane",
               "the target is off the transverse image plane", "the needle line misses the entry point")

#: The design model (no errors), shared: building a Calibration checks its five error sets.
_DESIGN = Calibration()

#: Fixed-point steps that move the guide line for a calibrated needle driver (each one
#: shrinks the miss by the square of the needle errors; three reach 1e-10 mm).
_COMPENSATION_ITERATIONS = 20


# ------------------------------------------------------------------ what a (geometry, calibration) fixes
@dataclass(frozen=True)
class _Setup:
    """The constants of planning with one geometry and calibration (kept on the calibration)."""

    geometry: RobotGeometry
    calibration: Calibration
    z1: float                     # the stage planes with their assembly offsets, mm
    z2: float
    max_tilt: float               # rad, with its 1e-12 tolerance
    stroke: tuple[float, float]   # needle insertion limits, mm
    needle: NeedleErrors | None   # None: the design driver (tip = T2 + u·s)
    probe_errors: ProbeErrors | None
    #: per stage (top, bottom): (name, StageGeometry, StageErrors, StageCompliance or None,
    #: (δx, δy) offset, plane z, its joints' slice of the eight)
    stages: tuple


def _setup(geometry: RobotGeometry, cal: Calibration) -> _Setup:
    cached = cal.__dict__.get("_plan_setup")
    if cached is not None and cached.geometry is geometry:
        return cached
    off = cal.assembly
    z1, z2 = geometry.z_t_mm + off.dz_t, geometry.z_b_mm + off.dz_b
    stages = tuple((name, geometry.stage(name), cal.stage(name), compliance_of(cal, name), offset, z, joints)
                   for name, offset, z, joints in (("top", (off.dx_t, off.dy_t), z1, slice(2, 4)),
                                                   ("bottom", (off.dx_b, off.dy_b), z2, slice(4, 6))))
    setup = _Setup(geometry=geometry, calibration=cal, z1=z1, z2=z2, max_tilt=geometry.max_tilt_rad + 1e-12,
                   stroke=geometry.needle.insertion_limits_mm, needle=None if cal.needle.is_zero() else cal.needle,
                   probe_errors=None if cal.probe.is_zero() else cal.probe, stages=stages)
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
    stages, margins, aims = [], [], []
    for (_, sg, errors, comp, (ox, oy), _, joints), end in zip(s.stages, (t1, t2)):
        near = None if current is None else current[..., joints]
        aims.append((end[0] - ox, end[1] - oy))
        sol = ops.stage_ik(*aims[-1], sg, errors, comp, near)
        stages.append(sol)
        margins.append(ops.margin(sol, sg, errors))
    top, bottom = stages
    code = ops.mark(code, top[2], _TOP)
    code = ops.mark(code, bottom[2], _BOTTOM)
    for margin in margins:
        code = ops.mark(code, margin >= g.min_singularity_margin_rad, _SINGULAR)
    lo, hi = s.stroke
    code = out["code"] = ops.mark(code, (insertion >= lo) & (insertion <= hi), _DEPTH)
    out.update(aims=tuple(aims), deltas=(top[3], bottom[3]), margins=margins)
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
