"""Safety rules of a needle robot (DESIGN.md §9), shared by every driver.

Never command a joint outside its limits; never move the positioner or the
probe while the needle is inserted; say which rule refused and by how much.
A reading is checked before it is believed (:func:`check_reading`), and a needle
whose position is not known counts as inserted (:func:`needle_inserted`).
"""

from __future__ import annotations

import numpy as np

from .errors import InterlockError, JointLimitError, ReadingFault, ShapeError
from .kinematics.robot import check_joint_limits, joint_limits
from .params import JOINT_NAMES, RobotGeometry

__all__ = ["check_move", "check_unhomed_move", "check_reading", "needle_inserted", "retracted", "insertion_steps",
           "insert_holding",
           "INSERTED_TOLERANCE_MM", "RETRACTED_BELOW_MM", "READING_MARGIN"]

#: Insertion at or below this counts as retracted, mm: float rounding only. One encoder count
#: of the rack (the twin's: 0.001 mm) is a thousand times more, so a needle that reads even one
#: count is inserted and the interlock holds.
INSERTED_TOLERANCE_MM = 1e-6
#: A needle may read this far behind its retracted end stop (0 mm) and still count as retracted,
#: mm: a drive stops at the nearest count, a few counts past a stop at most (ten counts of the
#: twin's 1-µm rack). A reading farther behind is not a needle position but a faulty reading.
RETRACTED_BELOW_MM = 0.01
#: How far beyond its limits a reading may lie before it is a faulty reading, per limit, as a
#: fraction of the limit's range: overshoot of a stopping drive, a homing switch beyond a
#: software limit. Physically a joint cannot be farther (its end stops).
READING_MARGIN = 0.05
#: The discs have no limit of their own (only their difference Δ): a disc reading beyond one
#: turn either way is not a position the stage can be in, rad.
_DISC_READING_LIMIT_RAD = 2.0 * np.pi
#: Index of the needle insertion in the joints (JOINT_NAMES order).
_NEEDLE_INSERTION = JOINT_NAMES.index("needle_insertion_mm")


def needle_inserted(q: np.ndarray) -> np.ndarray | bool:
    """Whether the needle counts as inserted at joints ``q`` (..., 8): the one interlock predicate.

    Retracted means an insertion within [-:data:`RETRACTED_BELOW_MM`, :data:`INSERTED_TOLERANCE_MM`]
    mm; anything else counts as inserted, including a NaN or infinite reading and one far behind
    the end stop (DESIGN.md §9: an unknown needle position counts as inserted).

    Parameters
    ----------
    q : array_like, shape (..., 8)
        Joints, rad and mm (JOINT_NAMES order).

    Returns
    -------
    bool or ndarray of bool, shape (...)

    Examples
    --------
    >>> needle_inserted(np.zeros(8)), needle_inserted(np.r_[np.zeros(7), np.nan])
    (False, True)
    >>> needle_inserted(np.r_[np.zeros(7), -30.0])  # a negative encoder: not believed
    True
    """
    s = np.asarray(q, float)[..., _NEEDLE_INSERTION]
    out = ~((s >= -RETRACTED_BELOW_MM) & (s <= INSERTED_TOLERANCE_MM))  # True for NaN
    return bool(out) if out.ndim == 0 else out


def check_reading(q: np.ndarray, geometry: RobotGeometry, *, what: str = "the encoders") -> None:
    """Refuse a joint reading (8,) that cannot be a position of the robot.

    A reading is believed only when every joint is finite and lies within its limits widened by
    :data:`READING_MARGIN` of the limit's range (a Δ by the same fraction of its range; a disc
    within one turn of zero either way); the needle, in addition, no farther than
    :data:`RETRACTED_BELOW_MM` behind its retracted end stop.

    Raises
    ------
    ReadingFault
        Naming the joint, its value and the range a reading must lie in.

    Examples
    --------
    >>> from trusbot.params import RobotGeometry
    >>> q = np.array([0, 0, 1.2, 1.9, 1.2, 1.9, 0, 30.0])
    >>> check_reading(q, RobotGeometry())
    >>> q[7] = -30.0
    >>> try:
    ...     check_reading(q, RobotGeometry())
    ... except ReadingFault as exc:
    ...     print(exc)
    the encoders read needle_insertion_mm = -30 mm, not a position of the robot (a reading lies in [-0.01, 105] mm)
    """
    q = np.asarray(q, float).reshape(8)
    for i, name in enumerate(JOINT_NAMES):
        if not np.isfinite(q[i]):
            raise ReadingFault(f"{what} read {name} = {q[i]}: not a number, the position is not known",
                               variable=f"aActualPos[{i + 1}]", value=float(q[i]))
    values = dict(zip(JOINT_NAMES, q.tolist()))
    values["delta_top_rad"] = q[3] - q[2]
    values["delta_bottom_rad"] = q[5] - q[4]
    bounds = {}
    for name, (lo, hi) in joint_limits(geometry).items():
        pad = READING_MARGIN * (hi - lo)
        bounds[name] = (lo - pad, hi + pad)
    bounds["needle_insertion_mm"] = (-RETRACTED_BELOW_MM, bounds["needle_insertion_mm"][1])
    for i in range(2, 6):
        bounds[JOINT_NAMES[i]] = (-_DISC_READING_LIMIT_RAD, _DISC_READING_LIMIT_RAD)
    for name, (lo, hi) in bounds.items():
        v = values[name]
        if not lo <= v <= hi:
            rad = name.endswith("_rad")
            unit = "°" if rad else " mm"
            show = (lambda x: f"{np.degrees(x):.4g}") if rad else (lambda x: f"{x:.4g}")
            idx = JOINT_NAMES.index(name) + 1 if name in JOINT_NAMES else 0
            raise ReadingFault(f"{what} read {name} = {show(v)}{unit}, not a position of the robot "
                               f"(a reading lies in [{show(lo)}, {show(hi)}]{unit})",
                               variable=f"aActualPos[{idx}]" if idx else "aActualPos", value=float(v))


def check_move(current: np.ndarray, target: np.ndarray, geometry: RobotGeometry,
               resolution: np.ndarray | None = None) -> None:
    """Refuse a move from ``current`` to ``target`` (both (8,)) that breaks a rule.

    The limits apply to what is commanded. A joint the move holds (target equal to
    its present value) is a measured value, and an encoder reads the nearest count:
    it may lie outside its limit by up to one count of ``resolution`` (a Δ, when both
    of its discs are held, by up to two: one per disc). So holding still, or inserting
    the needle while the positioner holds where the encoders put it, is never refused
    because the drive stopped a fraction of a count beyond the limit.

    Parameters
    ----------
    current, target : array_like, shape (8,)
        Present (measured) and commanded joints, rad and mm.
    geometry : RobotGeometry
        Whose joint limits apply.
    resolution : array_like, shape (8,), optional
        One encoder count per joint, rad or mm (default: no tolerance).

    Raises
    ------
    JointLimitError
        A target joint is outside its limits (a held joint: by more than one count; a Δ
        whose two discs are both held: by more than two).
    InterlockError
        A probe or positioner joint would move while the needle is inserted (now or
        at the target): retract first, move, then insert.

    Examples
    --------
    >>> from trusbot.params import RobotGeometry
    >>> q = np.array([0, 0, 0.0, np.radians(50) + 1e-6, 0, np.radians(40), 0, 0])
    >>> check_move(q, q, RobotGeometry(), resolution=np.full(8, 1.8e-5))  # held: accepted
    >>> moved = q.copy(); moved[7] = 5.0
    >>> check_move(q, moved, RobotGeometry(), resolution=np.full(8, 1.8e-5))  # needle only
    """
    current = np.asarray(current, float).reshape(8)
    target = np.asarray(target, float).reshape(8)
    unknown = [JOINT_NAMES[i] for i in np.flatnonzero(~np.isfinite(current))]
    if unknown:  # fails closed: a joint whose position is not known holds every move
        raise InterlockError(f"the present position of {', '.join(unknown)} is not known "
                             f"({', '.join(str(current[JOINT_NAMES.index(n)]) for n in unknown)}): "
                             "nothing may move until the encoders read again (reset and home)")
    if not np.all(np.isfinite(target)):
        check_joint_limits(target, geometry)  # names the non-finite joint
    if resolution is not None and not np.all(np.isfinite(np.asarray(resolution, float))):
        raise InterlockError(f"encoder resolution {np.asarray(resolution).tolist()} is not finite: "
                             "no tolerance can be given, nothing may move")
    held = np.abs(target - current) <= 1e-12
    if resolution is None or not held.any():
        check_joint_limits(target, geometry)
    else:
        _check_limits_holding(target, held, np.asarray(resolution, float).reshape(8), geometry)
    moved = [JOINT_NAMES[i] for i in range(6) if not held[i]]
    if moved:
        now, then = needle_inserted(current), needle_inserted(target)
        if now or then:
            inserted = current[7] if now else target[7]
            when = "is" if now else "would be"
            state = (f"reads {inserted:.3f} mm, behind its retracted end stop (not believed: it counts "
                     "as inserted)" if inserted < 0 else f"{when} inserted {inserted:.3f} mm")
            raise InterlockError(
                f"the needle {state}: {', '.join(moved)} may not move "
                "until it is retracted to 0 mm (retract first, then move, then insert)")


_LIMIT_JOINTS = {"probe_rotation_rad": [0], "probe_translation_mm": [1], "needle_rotation_rad": [6],
                 "needle_insertion_mm": [7], "delta_top_rad": [2, 3], "delta_bottom_rad": [4, 5]}


def _check_limits_holding(q: np.ndarray, held: np.ndarray, resolution: np.ndarray,
                          geometry: RobotGeometry) -> None:
    """:func:`check_joint_limits` with one count of slack for each held joint of a limit."""
    if not np.all(np.isfinite(q)):
        check_joint_limits(q, geometry)  # names the non-finite joint
    values = dict(zip(JOINT_NAMES, q.tolist()))
    values["delta_top_rad"] = q[3] - q[2]
    values["delta_bottom_rad"] = q[5] - q[4]
    for name, (lo, hi) in joint_limits(geometry).items():
        idx = _LIMIT_JOINTS[name]
        slack = float(resolution[idx].sum()) if held[idx].all() else 0.0
        v = values[name]
        if not lo - slack - 1e-12 <= v <= hi + slack + 1e-12:
            raise JointLimitError(name, v, lo, hi, "rad" if name.endswith("_rad") else "mm")


def check_unhomed_move(current: np.ndarray, target: np.ndarray) -> None:
    """Refuse a move of a robot that is not homed unless it is a needle-only retraction.

    Before homing (a needle left in at an emergency stop) the needle may only come out: every
    other joint within 1e-12 of where it reads, the insertion not deeper than now (1e-12 mm).
    Every driver calls this one rule before :func:`check_move`.

    Parameters
    ----------
    current, target : array_like, 8 values
        Joints read and commanded, JOINT_NAMES order, rad and mm.

    Raises
    ------
    InterlockError
        Naming the joints that would move, or that the needle would advance.
    """
    current = np.asarray(current, float).reshape(8)
    target = np.asarray(target, float).reshape(8)
    others = [JOINT_NAMES[i] for i in range(8) if i != _NEEDLE_INSERTION and not abs(target[i] - current[i]) <= 1e-12]
    advance = not target[_NEEDLE_INSERTION] <= current[_NEEDLE_INSERTION] + 1e-12
    if others or advance:
        what = f"{', '.join(others)} would move" if others else "the needle would advance"
        raise InterlockError(f"the robot is not homed: call home() first ({what}; only a "
                             "needle-only retraction is allowed before homing)")


def insertion_steps(current: np.ndarray, target: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """The safe order of moves from ``current`` to a planned ``target`` (both (8,)).

    ``retract`` the needle, ``align`` probe and positioner with it out, then ``insert``.
    Run the insert move through :func:`insert_holding`, so that it changes the needle only.
    """
    current = np.asarray(current, float).reshape(8)
    target = np.asarray(target, float).reshape(8)
    return [("retract", retracted(current)), ("align", retracted(target)), ("insert", target.copy())]


def retracted(q: np.ndarray) -> np.ndarray:
    """The joints ``q`` (..., 8) with the needle out: insertion 0 mm, every other joint as it is.

    The one place trusbot writes a retraction (DESIGN.md §9: retract first, as its own step);
    :func:`trusbot.insertion.retract_needle` commands it, :func:`insertion_steps` plans it.

    Parameters
    ----------
    q : array_like, shape (..., 8)
        Joints in JOINT_NAMES order, rad and mm; not changed.

    Returns
    -------
    ndarray, shape (..., 8)
        A new array: ``q`` with an insertion of 0 mm.

    Raises
    ------
    ShapeError
        ``q``'s last axis is not the 8 joints.

    Examples
    --------
    >>> float(retracted(np.r_[np.zeros(7), 42.0])[7]), needle_inserted(retracted(np.full(8, 3.0)))
    (0.0, False)
    """
    out = np.array(q, float)
    if out.shape[-1:] != (8,):
        raise ShapeError(f"joints of shape {out.shape}: expected (..., 8) (JOINT_NAMES order)")
    out[..., _NEEDLE_INSERTION] = 0.0
    return out


def insert_holding(now: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The insert move: the joints as they are ``now``, with the needle joints of ``target``.

    After the alignment the encoders leave probe and positioner a fraction of a count
    from their command; holding them where they are keeps the insert a needle-only move.
    """
    q = np.asarray(now, float).reshape(8).copy()
    q[6:8] = np.asarray(target, float).reshape(8)[6:8]
    return q

