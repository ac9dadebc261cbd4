"""Least-squares baselines and MAP with tolerance priors.

``lm``: scipy's Levenberg–Marquardt from zero with the analytic Jacobian, the
classical robot-calibration estimator. On this model it is unbiased but, over the
Δ range a stage uses, (δθ2 − δθ1, δr, δd1, δd2) trade against each other, so any
unmodeled error sends it far along that valley.

Stopping rule of ``lm`` (:data:`LM_FTOL`, :data:`LM_XTOL`): the parameters are scaled by
their manufacturing tolerances (``x_scale``), and the run stops when one iteration lowers
the sum of squares by less than 10⁻⁶ of itself, or moves x by less than 10⁻⁶ of its
(scaled) size. On 288 poses (576 residuals, SSR ≈ 576 σ²) 10⁻⁶ of the SSR is 6·10⁻⁴ of
one χ² unit: far below Δχ² = 1, the change that moves a parameter by one standard
deviation, so an iteration that gains less than that is not fitting the data any more,
it is sliding along the valley. Tolerances of 10⁻¹² let LM take 3× as many iterations
there (lengths drifting to 10⁴ mm) for the same held-out error: ``bench/calibration.py``
runs both rules on the same data.

``map``: the same residuals weighted by the residual scale σ the data show, plus
prior rows x_k / s_k with s_k the manufacturing tolerances (a Gaussian prior).
σ is re-estimated from the fit, SSR / (n − p_eff) with p_eff the trace of the data
part of the hat matrix (the effective number of parameters a prior leaves), never
below the tracker's σ; so on an ideal stage the prior barely matters and on a real
one it keeps the lengths physical. Optional robust loss (soft-ℓ1, with σ from the
median absolute residual) for outliers.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .solver_result import SolverResult

__all__ = ["fit_lm", "fit_map", "LSFit", "LM_FTOL", "LM_XTOL"]

LM_FTOL = 1e-6
LM_XTOL = 1e-6


@dataclass(frozen=True)
class LSFit(SolverResult):
    """Result of :func:`fit_lm` and :func:`fit_map`: the :class:`SolverResult` fields and more.

    ``fun`` is the fitness (eq. 7 or 8, mm²) at ``x``; ``nit`` counts Jacobian evaluations
    (one per Levenberg–Marquardt iteration, summed over MAP's rounds).

    Attributes
    ----------
    seconds : float
        Solver time.
    cov : ndarray, shape (p, p)
        Covariance of ``x`` (posterior covariance for MAP).
    sigma : float
        Residual scale per component, mm (the RMS of ``sigma_components`` when there are several).
    jac : ndarray, shape (n, p)
        Unweighted Jacobian of the residuals at ``x``.
    dof : float
        n − p (LM) or n − p_eff (MAP).
    sigma_components : ndarray, shape (k,), optional
        MAP with ``sigma_per_component``: the scale of each residual component, mm.
    component_sigma_mm : ndarray, shape (k,), optional
        MAP: each residual component's own rms at ``x`` (its share ν/k of the degrees of
        freedom, not floored), in the measurement's units, mm: where a misfit lies.
    """

    seconds: float
    cov: np.ndarray
    sigma: float
    jac: np.ndarray
    dof: float
    sigma_components: np.ndarray | None = None
    component_sigma_mm: np.ndarray | None = None


def _problem(fitness) -> tuple[Callable, Callable, int]:
    p = fitness.n_params

    def fun(x):
        return fitness.residuals(x).reshape(-1)

    def jac(x):
        return fitness.jacobian(x).reshape(-1, p)
    return fun, jac, p


def fit_lm(fitness, *, x0: np.ndarray | None = None, x_scale: np.ndarray | None = None,
           ftol: float = LM_FTOL, xtol: float = LM_XTOL, gtol: float = 1e-8) -> LSFit:
    """Unweighted least squares (Levenberg–Marquardt) on a fitness's residuals.

    Parameters
    ----------
    fitness : StageFitness or AssemblyFitness
        Any object with ``n_params``, ``residuals(x)`` (mm) and ``jacobian(x)`` (also
        :class:`~trusbot.calibration.compliance.StageComplianceFitness`).
    x0 : ndarray, shape (p,), optional
        Start (default zero).
    x_scale : ndarray, shape (p,), optional
        Parameter scales, e.g. the manufacturing tolerances (rad, mm); default 1.
    ftol, xtol : float
        The stopping rule of the module docstring: relative decrease of the sum of
        squares and relative step (in ``x_scale`` units) below which LM stops.
    gtol : float
        Gradient (cosine) tolerance of scipy's LM.

    Returns
    -------
    LSFit
        ``x`` (p,) in the parameters' units, ``cov`` = σ̂² (JᵀJ)⁺ with σ̂² = SSR / (n − p)
        (n the residual components; n − p at least 1), ``sigma`` = σ̂ (mm), ``dof``,
        ``fun`` the fitness at ``x`` (mm²), ``seconds`` of solver time.
    """
    from scipy.optimize import least_squares  # scipy costs ~0.3 s to import: only when fitting

    fun, jac, p = _problem(fitness)
    x0 = np.zeros(p) if x0 is None else np.asarray(x0, float)
    t0 = time.perf_counter()
    scale = 1.0 if x_scale is None else np.asarray(x_scale, float)
    sol = least_squares(fun, x0, jac=jac, method="lm", x_scale=scale, xtol=xtol, ftol=ftol, gtol=gtol)
    seconds = time.perf_counter() - t0
    r, J = sol.fun, sol.jac
    dof = max(r.size - p, 1)
    sigma2 = float(r @ r) / dof
    cov = sigma2 * np.linalg.pinv(J.T @ J)
    return LSFit(x=sol.x, fun=_fitness_at(fitness, sol.x), nfev=int(sol.nfev), nit=int(sol.njev or 0),
                 success=bool(sol.success), message=str(sol.message), seconds=seconds, cov=cov,
                 sigma=float(np.sqrt(sigma2)), jac=J, dof=float(dof))


def fit_map(fitness, prior_sd: np.ndarray, *, tracker_sigma_mm: float = 0.015,
            robust: bool = False, max_rounds: int = 10,
            sigma_per_component: bool = False, tol: float = 1e-12,
            covariance_per_component: bool = False) -> LSFit:
    """MAP estimate with Gaussian priors N(0, prior_sd²) and a data-estimated residual scale.

    Parameters
    ----------
    fitness : StageFitness or AssemblyFitness
        Any object with ``n_params``, ``residuals(x)`` (mm) and ``jacobian(x)``; starts at zero.
    prior_sd : ndarray, shape (p,)
        Prior standard deviations (manufacturing tolerances).
    tracker_sigma_mm : float
        Floor of the residual scale σ.
    robust : bool
        Soft-ℓ1 loss (f_scale 3σ) on the residuals, and σ from the median absolute
        residual, for outliers.
    max_rounds : int
        Re-estimations of σ.
    tol : float
        xtol, ftol and gtol of each round's solver (10⁻¹²; the compliance model's bilinear
        valley, where c_asym is weak, takes 10⁻⁹: far below one posterior sd).
    sigma_per_component : bool
        One residual scale per residual component (x, y of a stage; tip and T2 x, y, z of
        the assembly) instead of one for all: where the scatter is anisotropic (sag along
        y, a stage's in-plane scatter that leaves z exact) the posterior covariance then
        follows it instead of spreading the largest scatter over every direction.
    covariance_per_component : bool
        Fit with one residual scale but give the covariance of that estimate under each
        component's own scale s_c (the sandwich A⁻¹ (J_wᵀ S J_w + Λ) A⁻¹, A = J_wᵀ J_w + Λ,
        S = diag(s_c²/σ²) per row, Λ the prior precision): the point estimate is the
        one-scale fit's, its uncertainty follows anisotropic scatter (the assembly: the tip's
        in-plane error is the stages' scatter through the needle's lever, its error along
        the needle the tracker's alone). Equal to the posterior when the scales are equal.

    Returns
    -------
    LSFit
        ``cov`` the posterior covariance (J_wᵀ J_w + Λ)⁻¹ (or the sandwich), ``sigma`` the
        final σ, ``dof`` = n − p_eff.

    Notes
    -----
    A fitness whose residuals carry design weights (``fitness.residual_weights``, shape (k,):
    eq. 8's √α1, √α2 of the assembly) is fitted as it is, but its noise is the measurement's:
    a weighted component's scale is floored at w_c σ_t (not σ_t, which would take the
    tracker's noise as larger than it is by 1/w_c), and ``sigma``/``sigma_components`` are
    given in the measurement's units (σ_w / w), the tracker's σ their null value.
    """
    from scipy.optimize import least_squares

    fun, jac, p = _problem(fitness)
    prior_sd = np.asarray(prior_sd, float)
    prior_precision = np.diag(1.0 / prior_sd**2)
    x = np.zeros(p)
    k_all = int(np.shape(fitness.residuals(x))[-1])
    k = k_all if sigma_per_component else 1
    n_rows = fun(x).size // k
    design = getattr(fitness, "residual_weights", None)
    design = np.ones(k_all) if design is None else np.asarray(design, float).reshape(k_all)
    # the weighted residuals' own units: a component's tracker floor is w_c σ_t
    unit = design if sigma_per_component else np.array([np.sqrt(np.mean(design**2))])
    unit = np.where(unit > 0, unit, 1.0)  # a component of weight 0 is all zeros: any scale
    floor = float(tracker_sigma_mm) * unit
    sigma = floor.copy()
    t0 = time.perf_counter()
    nfev = njev = 0
    for _ in range(max_rounds):
        w = np.tile(sigma, n_rows)  # the scale of each residual (components vary fastest)

        def wfun(z, w=w):
            return np.concatenate([fun(z) / w, z / prior_sd])

        def wjac(z, w=w):
            return np.vstack([jac(z) / w[:, None], np.diag(1.0 / prior_sd)])
        kwargs = dict(loss="soft_l1", f_scale=3.0, method="trf") if robust else dict(method="lm")
        sol = least_squares(wfun, x, jac=wjac, xtol=tol, ftol=tol, gtol=tol, **kwargs)
        nfev += int(sol.nfev)
        njev += int(sol.njev or 0)
        x = sol.x
        r, Jd = fun(x), jac(x)
        Jw = Jd / w[:, None]
        JtJ = Jw.T @ Jw
        # effective parameters: trace of the data part of the hat matrix
        A = JtJ + prior_precision
        p_eff = float(np.trace(np.linalg.solve(A, JtJ)))
        dof = max(r.size - p_eff, 1.0)
        rc = r.reshape(n_rows, k)
        if robust:  # a scale the outliers do not inflate: the normalised MAD
            spread = 1.4826 * np.median(np.abs(rc), axis=0) * np.sqrt(r.size / dof)
        else:
            spread = np.sqrt(np.sum(rc * rc, axis=0) / (dof / k))
        new_sigma = np.maximum(floor, spread)
        converged = bool(np.all(np.abs(new_sigma - sigma) <= 1e-3 * sigma))
        sigma = new_sigma
        if converged:
            break
    seconds = time.perf_counter() - t0
    # posterior covariance at the final σ (Jd is that of the last round's x)
    w = np.tile(sigma, n_rows)
    Jw = Jd / w[:, None]
    cov = np.linalg.inv(Jw.T @ Jw + prior_precision)
    rk = r.reshape(-1, k_all)
    own = np.sqrt(np.sum(rk * rk, axis=0) / (dof / k_all)) / np.where(design > 0, design, 1.0)
    if covariance_per_component and k == 1 and k_all > 1:
        rc = r.reshape(-1, k_all)
        spread_c = np.sqrt(np.sum(rc * rc, axis=0) / (dof / k_all))
        scales = np.maximum(float(tracker_sigma_mm) * np.where(design > 0, design, 1.0), spread_c)
        S = np.tile((scales / sigma[0]) ** 2, rc.shape[0])
        cov = cov @ (Jw.T @ (S[:, None] * Jw) + prior_precision) @ cov
        cov = 0.5 * (cov + cov.T)
    real = sigma / unit  # in the measurement's units (module notes)
    return LSFit(x=x, fun=_fitness_at(fitness, x), nfev=nfev, nit=njev, success=bool(sol.success),
                 message=str(sol.message), seconds=seconds, cov=cov,
                 sigma=float(np.sqrt(np.mean(real**2))), jac=Jd, dof=dof,
                 sigma_components=real if sigma_per_component else None, component_sigma_mm=own)


def _fitness_at(fitness, x: np.ndarray) -> float:
    return float(fitness(np.asarray(x, float)[None, :])[0])
