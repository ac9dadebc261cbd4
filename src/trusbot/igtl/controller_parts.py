"""What the BRP controller and its extensions share: the fault it finds, the needle pose it sends, its log's words.

:class:`~trusbot.igtl.brp.BRPController` and the controllers built on it
(:class:`~trusbot.igtl.needle_feedback.NeedleFeedbackController`) raise and catch the same
:class:`ControllerFault`, send needle poses made the same way (:func:`needle_pose`) and write
vectors in their log lines alike (:func:`format_vector`); this module is their one home.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ControllerFault", "needle_pose", "format_vector"]


class ControllerFault(Exception):
    """A fault the controller itself detected (a reading, an arrival, a time bound)."""


def needle_pose(tip: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """A pose (4, 4) whose z column is the needle axis (into the patient) and origin the tip.

    Parameters
    ----------
    tip : array_like, shape (3,), mm
    axis : array_like, shape (3,)
        The needle's direction (any length > 0; not along x, which the x column is made from).

    Returns
    -------
    ndarray, shape (4, 4)
        Rotation columns x (the base x made perpendicular to the axis), y = z × x, z (the unit axis);
        translation the tip.

    >>> needle_pose([1.0, 2.0, -180.0], [0.0, 0.0, -2.0])[:3].tolist()
    [[1.0, 0.0, 0.0, 1.0], [0.0, -1.0, 0.0, 2.0], [0.0, 0.0, -1.0, -180.0]]
    """
    a = np.asarray(axis, float)
    z = a / np.linalg.norm(a)
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, np.asarray(tip, float)
    return T


def format_vector(v) -> str:
    """Numbers of ``v`` (any shape) for a log line: "(1.000, -2.500)", mm or rad to three decimals.

    >>> format_vector([1, -2.5])
    '(1.000, -2.500)'
    """
    return "(" + ", ".join(f"{x:.3f}" for x in np.asarray(v, float).reshape(-1)) + ")"
