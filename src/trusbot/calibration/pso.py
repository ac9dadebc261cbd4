"""Particle swarm optimisation as the paper defines it (§3.2.2, eqs. 5–6).

    V ← ω V + c1 μ (pbest − P) + c2 η (gbest − P),   |V_j| ≤ v_max,j      (5)
    P ← P + V                                                           (6)

μ, η are drawn per particle and dimension from U(0, 1). Positions that leave the
bounds are reflected back inside (and their velocity reversed). The whole swarm
is evaluated in one call ``fun(X)`` with X of shape (particles, dimensions);
non-finite fitness counts as the worst. The run stops when the best fitness has
improved by less than ``ftol`` (relative) over ``patience`` iterations and the
swarm has gathered round the best position, or at ``max_iter``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..errors import ConfigError
from ..randomness import RNGLike, as_generator
from .solver_result import SolverResult

__all__ = ["PSOOptions", "PSOResult", "pso"]


@dataclass(frozen=True)
class PSOOptions:
    """Swarm settings.

    Attributes
    ----------
    n_particles : int
        Swarm size, ≥ 2.
    max_iter : int
        Most iterations, ≥ 1.
    inertia : float
        ω of eq. (5).
    cognitive, social : float
        c1, c2 of eq. (5).
    vmax_fraction : float
        v_max per dimension as a fraction of the bounds' width.
    ftol : float
        Relative improvement of the best fitness below which an iteration counts as stalled.
    patience : int
        Stalled iterations in a row that end the run ...
    xtol : float
        ... once the swarm has also gathered: every particle within ``xtol`` × the
        bounds' width of the best position (a stalled but spread swarm is still searching).
    """

    n_particles: int = 40
    max_iter: int = 300
    inertia: float = 0.7298
    cognitive: float = 1.49618
    social: float = 1.49618
    vmax_fraction: float = 0.2
    ftol: float = 1e-10
    patience: int = 25
    xtol: float = 1e-4

    def __post_init__(self) -> None:
        if self.n_particles < 2 or self.max_iter < 1 or self.patience < 1:
            raise ConfigError("n_particles must be >= 2, max_iter and patience >= 1")
        if not 0 < self.vmax_fraction <= 1:
            raise ConfigError(f"vmax_fraction = {self.vmax_fraction} must lie in (0, 1]")


@dataclass(frozen=True)
class PSOResult(SolverResult):
    """Outcome of :func:`pso`: the :class:`SolverResult` fields and the history.

    ``x`` is the best position found, ``nfev`` counts particles × swarm calls, ``nit`` the
    iterations, ``success`` a stop on the tolerance rather than the iteration cap.

    Attributes
    ----------
    history : ndarray, shape (nit + 1,)
        Best fitness after each iteration (index 0: the initial swarm).
    """

    history: np.ndarray = field(repr=False)


def _reflect(X: np.ndarray, V: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
    """Reflect positions at the bounds, in place; reverse the velocity of those that hit."""
    for _ in range(2):
        low, high = X < lower, X > upper
        X[:] = np.where(low, 2 * lower - X, np.where(high, 2 * upper - X, X))
        V[:] = np.where(low | high, -V, V)
    np.clip(X, lower, upper, out=X)  # a step larger than the box: land on the edge


def pso(fun: Callable[[np.ndarray], np.ndarray], bounds: tuple[np.ndarray, np.ndarray], *,
        options: PSOOptions = PSOOptions(), rng: RNGLike = None,
        x0: np.ndarray | None = None,
        callback: Callable[[PSOResult], None] | None = None) -> PSOResult:
    """Minimise ``fun`` over a box with the paper's PSO.

    Parameters
    ----------
    fun : callable
        ``fun(X) -> f`` with X shape (n_particles, D) and f shape (n_particles,).
    bounds : (lower, upper)
        Arrays of shape (D,), upper > lower, in the parameters' units.
    options : PSOOptions
        Swarm size, ω, c1, c2, v_max and the stopping rule (eqs. 5–6).
    rng : int, numpy.random.Generator or None, optional
        The random stream (:mod:`trusbot.randomness`): a seed, or a Generator that is
        advanced; ``rng=N`` and ``rng=np.random.default_rng(N)`` give the same result.
    x0 : ndarray, shape (D,), optional
        A starting guess, placed as one particle (the others are uniform in the box).
    callback : callable, optional
        ``callback(intermediate_result)`` after each iteration, as scipy's: a
        :class:`PSOResult` of the run so far (``nit`` iterations, ``x`` and ``fun`` the best
        yet, ``history`` up to now, ``success`` False; :mod:`trusbot.progress`).

    Returns
    -------
    PSOResult
        ``x`` (D,) the best position, ``fun`` its fitness (inf if none was finite), ``nfev`` =
        particles × (nit + 1), ``nit``, ``success`` (stopped on ftol/patience/xtol rather than
        ``max_iter``), ``history`` (nit + 1,).

    Raises
    ------
    ConfigError
        Bounds of different shapes or without upper > lower.

    Examples
    --------
    >>> res = pso(lambda X: np.sum((X - 0.3) ** 2, axis=1), (np.full(3, -1.0), np.full(3, 1.0)), rng=1)
    >>> bool(np.allclose(res.x, 0.3, atol=1e-4))
    True
    """
    lower = np.asarray(bounds[0], float).reshape(-1)
    upper = np.asarray(bounds[1], float).reshape(-1)
    if lower.shape != upper.shape or not np.all(upper > lower):
        raise ConfigError("bounds must be two arrays of the same shape with upper > lower")
    rng = as_generator(rng)
    n, d = options.n_particles, lower.size
    width = upper - lower
    vmax = options.vmax_fraction * width

    def evaluate(X):
        f = np.asarray(fun(X), float).reshape(n)
        if not math.isfinite(f.sum()):  # one reduction instead of isfinite + all
            f = np.where(np.isfinite(f), f, np.inf)
        return f

    X = lower + rng.random((n, d)) * width
    if x0 is not None:
        X[0] = np.clip(np.asarray(x0, float).reshape(d), lower, upper)
    V = rng.uniform(-1.0, 1.0, (n, d)) * vmax
    f = evaluate(X)
    pbest, pbest_f = X.copy(), f.copy()
    g = int(np.argmin(pbest_f))
    gbest, gbest_f = pbest[g].copy(), float(pbest_f[g])
    history = [gbest_f]
    stalled, nit, success = 0, 0, False
    message = f"reached max_iter = {options.max_iter}"
    w, c1, c2 = options.inertia, options.cognitive, options.social
    # μ and η for a block of iterations at once: the per-iteration cost is then a few
    # array operations on (particles, dimensions), which is what the swarm costs.
    block = 32
    draws = np.empty(0)
    tmp = np.empty((n, d))
    neg_vmax = -vmax
    for nit in range(1, options.max_iter + 1):
        k = (nit - 1) % block
        if k == 0:
            draws = rng.random((block, 2, n, d))
            draws[:, 0] *= c1
            draws[:, 1] *= c2
        V *= w
        np.subtract(pbest, X, out=tmp)
        tmp *= draws[k, 0]
        V += tmp
        np.subtract(gbest, X, out=tmp)
        tmp *= draws[k, 1]
        V += tmp
        np.minimum(V, vmax, out=V)  # the clamp of eq. (5); two ufuncs cost less than np.clip
        np.maximum(V, neg_vmax, out=V)
        X += V
        if (X < lower).any() or (X > upper).any():
            _reflect(X, V, lower, upper)
        f = evaluate(X)
        better = f < pbest_f
        if better.any():
            pbest[better] = X[better]
            pbest_f[better] = f[better]
        g = int(pbest_f.argmin())
        previous = gbest_f
        if pbest_f[g] < gbest_f:
            gbest, gbest_f = pbest[g].copy(), float(pbest_f[g])
        history.append(gbest_f)
        if callback is not None:
            callback(PSOResult(x=gbest.copy(), fun=gbest_f, nfev=n * (nit + 1), nit=nit, success=False,
                               message=f"iteration {nit}", history=np.array(history)))
        if math.isfinite(previous) and previous - gbest_f <= options.ftol * max(abs(previous), 1e-300):
            stalled += 1
        else:
            stalled = 0
        if stalled >= options.patience and np.max(np.abs(X - gbest) / width) <= options.xtol:
            success = True
            message = (f"best fitness improved by less than ftol for {options.patience} iterations "
                       "with the swarm gathered")
            break
    return PSOResult(x=gbest, fun=gbest_f, nfev=n * (nit + 1), nit=nit, success=success,
                     message=message, history=np.array(history))
