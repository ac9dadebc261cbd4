"""Deprecated: :func:`~trusbot.planning.plan` takes targets of shape ``(..., 3)`` itself.

``plan_many(targets, entries=e, directions=d, ...)`` is ``plan(targets, entry=e, direction=d,
strict=False, ...)`` and returns its :class:`~trusbot.planning.Plan`; ``PlanBatch`` is that
class. Kept for one release.
"""

from __future__ import annotations

import warnings

import numpy as np

from .errors import ShapeError, TrusbotError
from .planning import Plan, plan

__all__ = ["PlanBatch", "plan_many"]

#: Deprecated name of :class:`~trusbot.planning.Plan` (a batch is a Plan of shape (N,)).
PlanBatch = Plan


def plan_many(targets, *, entries=None, directions=None, **kwargs) -> Plan:
    """Deprecated: ``plan(targets, entry=entries, direction=directions, strict=False, **kwargs)``.

    Parameters
    ----------
    targets : array_like, shape (N, 3), mm
        Targets in the base frame.
    entries, directions : array_like, shape (N, 3) or (3,), optional
        :func:`~trusbot.planning.plan`'s ``entry`` and ``direction``.
    **kwargs
        As :func:`~trusbot.planning.plan`.

    Returns
    -------
    Plan
        Shape (N,): ``reachable``, ``status`` and ``reason`` per target.
    """
    warnings.warn("plan_many() is deprecated: plan() takes targets of shape (..., 3)", DeprecationWarning,
                  stacklevel=2)
    try:
        t = np.asarray(targets, dtype=float)
    except (TypeError, ValueError):
        raise TrusbotError(f"targets must be numbers (x, y, z in mm), got {targets!r}") from None
    if t.ndim != 2 or t.shape[1] != 3:
        raise ShapeError(f"targets must have shape (N, 3) (x, y, z in mm), got {np.shape(targets)}")
    return plan(t, entry=entries, direction=directions, strict=False, **kwargs)
