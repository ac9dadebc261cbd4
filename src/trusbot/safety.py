"""Safety rules of a needle robot (DESIGN.md §9), shared by every driver.

Never command a joint outside its limits; never move the positioner or the
probe while the needle is inserted; say which rule refused and by how much.
"""

from __future__ import annotations

import numpy as np

from .errors import InterlockError, JointLimitError
from .kinematics.robot import check_joint_limits, joint_limits
from .params import JOINT_NAMES, RobotGeometry

__all__ = ["check_move", "insertion_steps", "insert_holding", "INSERTED_TOLERANCE_MM"]

#: Insertion at or below this counts as retracted, mm: float rounding only. One encoder count
#: of the rack (the twin's: 0.001 mm) is a thousand times more, so a needle that reads even one
#: count is inserted and the interlock holds.
INSERTED_TOLERANCE_MM = 1e-6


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
    held = np.abs(target - current) <= 1e-12
    if resolution is None or not held.any():
        check_joint_limits(target, geometry)
    else:
        _check_limits_holding(target, held, np.asarray(resolution, float).reshape(8), geometry)
    moved = [JOINT_NAMES[i] for i in range(6) if not held[i]]
    if moved:
        inserted = max(current[7], target[7])
        if inserted > INSERTED_TOLERANCE_MM:
            when = "is" if current[7] > INSERTED_TOLERANCE_MM else "would be"
            raise InterlockError(
                f"the needle {when} inserted {inserted:.3f} mm: {', '.join(moved)} may not move "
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


def insertion_steps(current: np.ndarray, target: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """The safe order of moves from ``current`` to a planned ``target`` (both (8,)).

    ``retract`` the needle, ``align`` probe and positioner with it out, then ``insert``.
    Run the insert move through :func:`insert_holding`, so that it changes the needle only.
    """
    retract = np.asarray(current, float).reshape(8).copy()
    retract[7] = 0.0
    align = np.asarray(target, float).reshape(8).copy()
    align[7] = 0.0
    return [("retract", retract), ("align", align), ("insert", np.asarray(target, float).reshape(8).copy())]


def insert_holding(now: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The insert move: the joints as they are ``now``, with the needle joints of ``target``.

    After the alignment the encoders leave probe and positioner a fraction of a count
    from their command; holding them where they are keeps the insert a needle-only move.
    """
    q = np.asarray(now, float).reshape(8).copy()
    q[6:8] = np.asarray(target, float).reshape(8)[6:8]
    return q

