"""Leave-one-group-out (jackknife) standard deviations of a fit whose readings come in groups.

Readings that share an error (the readings of one positioner pose share that pose's error of
T1 and T2) are not independent, and a model-based covariance that assumes they are
understates the uncertainty. Refitting with each of the K groups left out in turn gives
estimates x_(1) … x_(K) and

    sd = sqrt((K − 1)/K · Σ_g (x_(g) − x̄)²),   x̄ = (1/K) Σ_g x_(g),

which sees the shared errors (the jackknife standard error, Efron & Tibshirani 1993, ch. 11).
With few groups it is itself uncertain (7 groups: ±30 %).
:func:`~trusbot.calibration.serial.pose_jackknife_std` applies it to the needle driver's
calibration.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["MIN_GROUPS", "positioner_pose_groups", "leave_one_group_out_std"]

#: Fewer groups than this give no jackknife (three refits say next to nothing of a spread).
MIN_GROUPS = 4


def positioner_pose_groups(positioner: np.ndarray) -> np.ndarray:
    """Index of each row's positioner pose: rows with the same four joints, to 1e-6 rad.

    Parameters
    ----------
    positioner : array_like, shape (N, 4)
        The positioner joints of each reading, rad.

    Returns
    -------
    ndarray of int, shape (N,)
        The pose of each row, 0 … K − 1 (in the order of the sorted joints).
    """
    keys = np.round(np.asarray(positioner, float) / 1e-6).astype(np.int64)
    _, index = np.unique(keys, axis=0, return_inverse=True)
    return index.reshape(-1)


def leave_one_group_out_std(groups: np.ndarray, refit: Callable[[np.ndarray], np.ndarray],
                            min_groups: int = MIN_GROUPS) -> np.ndarray | None:
    """Jackknife standard deviations of ``refit``'s estimate, leaving one group out at a time.

    Parameters
    ----------
    groups : array_like of int, shape (N,)
        The group of each reading, 0 … K − 1.
    refit : callable
        ``refit(keep)`` with ``keep`` a boolean mask (N,) of the readings to use returns the
        estimate (p,) from them, in the estimate's units.
    min_groups : int
        Fewer groups give None.

    Returns
    -------
    ndarray, shape (p,), or None
        sqrt((K − 1)/K · Σ_g (x_(g) − x̄)²) per component, in the estimate's units; None with
        fewer than ``min_groups`` groups.
    """
    groups = np.asarray(groups, int).reshape(-1)
    k = int(groups.max()) + 1 if groups.size else 0
    if k < min_groups:
        return None
    X = np.array([np.asarray(refit(groups != g), float) for g in range(k)])
    return np.sqrt((k - 1) / k * np.sum((X - X.mean(axis=0)) ** 2, axis=0))
