"""The fields every solver's result has (the names of scipy's ``OptimizeResult``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SolverResult"]


@dataclass(frozen=True)
class SolverResult:
    """What a minimisation found; solvers return a subclass and never raise on non-convergence.

    Attributes
    ----------
    x : ndarray, shape (D,)
        The solution (parameter vector; rad and mm as the parameters).
    fun : float
        Fitness at ``x`` (eq. 7 or 8: mean squared distance, mm²).
    nfev : int
        Fitness evaluations.
    nit : int
        Iterations (PSO iterations, InfoPSO sweeps, least-squares Jacobian evaluations).
    success : bool
        True when the solver stopped on its tolerance rather than on an iteration cap.
    message : str
        Why it stopped.
    """

    x: np.ndarray
    fun: float
    nfev: int
    nit: int
    success: bool
    message: str
