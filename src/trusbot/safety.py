"""Safety rules of a needle robot (DESIGN.md §9), shared by every driver.

Never command a joint outside its limits; never move the positioner or the
probe while the needle is inserted; say which rule refused and by how much.
"""

from __future__ import annotations

import numpy as np

from .errors import InterlockError
from .kinematics.robot import check_joint_limits
from .params import JOINT_NAMES, RobotGeometry

__all__ = ["check_move", "insertion_steps", "insert_holding", "INSERTED_TOLERANCE_MM"]

#: Insertion below this counts as retracted, mm (one encoder count of the rack is far smaller).
INSERTED_TOLERANCE_MM = 1e-6


def check_move(current: np.ndarray, target: np.ndarray, geometry: RobotGeometry) -> None:
    """Refuse a move from ``current`` to ``target`` (both (8,)) that breaks a rule.

    Raises
    ------
    JointLimitError
        A target joint is outside its limits.
    InterlockError
        A probe or positioner joint would move while the needle is inserted (now or
        at the target): retract first, move, then insert.
    """
    current = np.asarray(current, float).reshape(8)
    target = np.asarray(target, float).reshape(8)
    check_joint_limits(target, geometry)
    moved = [JOINT_NAMES[i] for i in range(6) if abs(target[i] - current[i]) > 1e-12]
    if moved:
        inserted = max(current[7], target[7])
        if inserted > INSERTED_TOLERANCE_MM:
            when = "is" if current[7] > INSERTED_TOLERANCE_MM else "would be"
            raise InterlockError(
                f"the needle {when} inserted {inserted:.3f} mm: {', '.join(moved)} may not move "
                "until it is retracted to 0 mm (retract first, then move, then insert)")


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

