"""InfoPSO (§3.2.4, Fig. 13): PSO run stepwise over groups of parameters.

The groups come from the informative values (largest first). Each step runs PSO
on one group with the other parameters held at zero (not identified yet) or at
their identified values; a sweep runs every group once; sweeps repeat until no
parameter changes by more than its tolerance, or a cap (the paper's rule).

Two additions of ours, on by default (``rule="trusbot"``) and off with
``rule="paper"``: each step's swarm includes the group's present values as one
particle, so a sweep can keep a parameter unchanged and the fitness never rises;
and the sweeps also stop when a sweep no longer lowers the fitness. The report
shows both rules side by side, so neither is credited with what the other does.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from ..errors import ConfigError
from ..randomness import RNGLike, as_generator
from .pso import PSOOptions, PSOResult, pso
from .solver_result import SolverResult

__all__ = ["INFOPSO_RULES", "InfoPSOOptions", "InfoPSOResult", "infopso"]

#: Stopping rules of the sweep: the paper's, and ours (see the module docstring).
INFOPSO_RULES = ("trusbot", "paper")


@dataclass(frozen=True)
class InfoPSOOptions:
    """Settings of the stepwise sweep.

    Attributes
    ----------
    pso : PSOOptions
        Swarm settings of every step.
    max_sweeps : int
        Most sweeps over the groups.
    change_tolerance : float
        A sweep "changes" a parameter if it moves by more than this fraction of the
        parameter's scale (its tolerance).
    sweep_ftol : float
        With ``rule="trusbot"``: a sweep that lowers the fitness by less than this
        fraction changes nothing that matters, and the sweeps stop (on a real stage
        the parameters would otherwise creep along the unidentifiable valley).
    rule : {"trusbot", "paper"}
        ``"paper"``: stop only when no parameter changes (or at ``max_sweeps``), and
        start every step's swarm at random. ``"trusbot"`` adds the no-gain stop and
        seeds each step's swarm with the group's present values.
    """

    pso: PSOOptions = PSOOptions(n_particles=16, max_iter=300, patience=20, xtol=1e-3)
    max_sweeps: int = 10
    change_tolerance: float = 1e-3
    sweep_ftol: float = 1e-4
    rule: str = "trusbot"

    def __post_init__(self) -> None:
        if self.rule not in INFOPSO_RULES:
            raise ConfigError(f"InfoPSO rule {self.rule!r} is not one of {', '.join(INFOPSO_RULES)}")


@dataclass(frozen=True)
class InfoPSOResult(SolverResult):
    """Outcome of :func:`infopso`: the :class:`SolverResult` fields and the steps.

    ``nit`` counts sweeps over the groups; ``success`` is a stop on the change (or no-gain)
    rule rather than at ``max_sweeps``.

    Attributes
    ----------
    history : list of float
        Fitness before the first sweep and after each sweep.
    steps : list of PSOResult
        One PSO per group per sweep, in order.
    seconds : float
        Solver time, s.
    """

    history: list
    steps: list[PSOResult]
    seconds: float


def infopso(fun: Callable[[np.ndarray], np.ndarray], groups: Sequence[Sequence[int]],
            bounds: tuple[np.ndarray, np.ndarray], scale: np.ndarray, *,
            options: InfoPSOOptions = InfoPSOOptions(),
            rng: RNGLike = None,
            x0: np.ndarray | None = None,
            callback: Callable[[InfoPSOResult], None] | None = None) -> InfoPSOResult:
    """Minimise ``fun`` group by group.

    Parameters
    ----------
    fun : callable
        Vectorised fitness over full parameter vectors, (P, D) → (P,).
    groups : sequence of index sequences
        The groups, in the order to identify them.
    bounds : (lower, upper)
        Full-dimension box, shape (D,) each.
    scale : ndarray, shape (D,)
        Per-parameter scale for the change test (tolerances), in the parameters' units.
    options : InfoPSOOptions
        The sweep's rule, caps and tolerances, and every step's swarm.
    rng : int, numpy.random.Generator or None, optional
        The random stream of all steps (:mod:`trusbot.randomness`), as :func:`~trusbot.calibration.pso`'s.
    x0 : ndarray, shape (D,), optional
        Starting values (default zero: "not identified yet").
    callback : callable, optional
        ``callback(intermediate_result)`` after each step, as scipy's: an
        :class:`InfoPSOResult` of the run so far (``nit`` the sweep under way, ``steps`` the
        steps done, ``history`` of the finished sweeps, ``x`` and ``fun`` as they stand,
        ``success`` False; :mod:`trusbot.progress`).

    Returns
    -------
    InfoPSOResult
        ``x`` (D,) in the parameters' units (a group never stepped keeps ``x0``), ``fun`` the
        fitness there (the last step's best), ``nfev`` (the initial point counts one),
        ``nit`` sweeps, ``success`` a stop on the change or no-gain rule, ``history``,
        ``steps``, ``seconds``.
    """
    rng = as_generator(rng)
    lower, upper = (np.asarray(b, float) for b in bounds)
    x = np.zeros(lower.size) if x0 is None else np.asarray(x0, float).copy()
    scale = np.asarray(scale, float)
    t0 = time.perf_counter()
    steps: list[PSOResult] = []
    history = [float(fun(x[None, :])[0])]
    nfev, converged, sweep = 1, False, 0
    for sweep in range(1, options.max_sweeps + 1):
        before = x.copy()
        for k, group in enumerate(groups):
            idx = np.asarray(group, int)

            def sub(Xg, idx=idx):
                X = np.broadcast_to(x, (Xg.shape[0], x.size)).copy()
                X[:, idx] = Xg
                return fun(X)
            seed_particle = x[idx] if options.rule == "trusbot" else None
            res = pso(sub, (lower[idx], upper[idx]), options=options.pso, rng=rng, x0=seed_particle)
            x[idx] = res.x
            nfev += res.nfev
            steps.append(res)
            if callback is not None:
                callback(InfoPSOResult(x=x.copy(), fun=res.fun, nfev=nfev, nit=sweep, success=False,
                                       message=f"sweep {sweep}, group {k + 1} of {len(groups)}",
                                       history=list(history), steps=list(steps),
                                       seconds=time.perf_counter() - t0))
        history.append(steps[-1].fun)
        unchanged = np.all(np.abs(x - before) <= options.change_tolerance * scale)
        no_gain = (options.rule == "trusbot"
                   and history[-2] - history[-1] <= options.sweep_ftol * history[-2])
        if unchanged or no_gain:
            converged = True
            break
    # the last step's best is the fitness at x: each step only changes its own group
    message = (f"{sweep} sweeps: " + ("the last changed nothing that matters" if converged
                                      else "stopped at max_sweeps"))
    return InfoPSOResult(x=x, fun=steps[-1].fun, nfev=nfev, nit=sweep, success=converged,
                         message=message, history=history, steps=steps,
                         seconds=time.perf_counter() - t0)
