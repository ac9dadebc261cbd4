"""One entry point per calibration step: a stage (eq. 7), the assembly (eq. 8).

Methods: ``infopso`` (the paper's), ``pso`` (the paper's "traditional PSO", all
parameters at once), ``lm`` (least squares from zero) and ``map`` (least squares
with tolerance priors and a data-estimated residual scale). All report the same
:class:`CalibrationResult`; the LS methods add standard deviations and
correlations, and every method reports the observability of its poses.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from ..errors import TrusbotError
from ..io.measurements import AssemblyData, StageData
from ..params import AssemblyErrors, Calibration, RobotGeometry, StageErrors, StageGeometry
from ..progress import Progress
from ..randomness import RNGLike, as_generator
from .fitness import AssemblyFitness, StageFitness, average_error_mm
from .identifiability import covariance_report, observability
from .infopso import InfoPSOOptions, infopso
from .informative import groups_by_magnitude, informative_values
from .least_squares import fit_lm, fit_map
from .methods import METHODS
from ..tolerances import PHYSICAL_LENGTH_LIMIT_MM, ManufacturingTolerances
from .pso import PSOOptions, pso
from .result import CalibrationResult

__all__ = ["METHODS", "CalibrationOptions", "calibrate_stage", "calibrate_assembly",
           "stage_bounds", "assembly_bounds"]


def stage_bounds(geometry: StageGeometry = StageGeometry()) -> tuple[np.ndarray, np.ndarray]:
    """The PSO search box of the stage errors (rad, mm).

    Wide on purpose — the paper's traditional PSO returned δr ≈ 59 mm, so its box
    held that — and cut so that no length becomes shorter than 40 % of its design.
    """
    lower = np.array([-0.2, -0.2, -0.6 * geometry.r_mm, -0.6 * geometry.d1_mm,
                      -0.6 * geometry.d2_mm, -10.0, -10.0])
    upper = np.array([0.2, 0.2, 60.0, 60.0, 60.0, 10.0, 10.0])
    return lower, upper


def assembly_bounds() -> tuple[np.ndarray, np.ndarray]:
    """The PSO search box of the six assembly offsets, mm."""
    b = np.array([10.0, 10.0, 20.0, 10.0, 10.0, 20.0])
    return -b, b


@dataclass(frozen=True)
class CalibrationOptions:
    """Settings shared by the methods.

    Attributes
    ----------
    tolerances : ManufacturingTolerances
        MAP priors, and the scale of the observability analysis.
    tracker_sigma_mm : float
        Floor of MAP's residual scale.
    pso : PSOOptions
        Swarm of the traditional PSO.
    infopso : InfoPSOOptions
    robust : bool
        MAP with a soft-ℓ1 loss.
    sigma_per_component : bool
        MAP with one residual scale per residual component (x, y, z): its covariance
        then follows anisotropic scatter (:func:`~trusbot.calibration.least_squares.fit_map`).
    alpha1 : float
        Weight of the tip in eq. (8).
    """

    tolerances: ManufacturingTolerances = field(default_factory=ManufacturingTolerances)
    tracker_sigma_mm: float = 0.015
    pso: PSOOptions = PSOOptions(n_particles=60, max_iter=600, patience=40)
    infopso: InfoPSOOptions = InfoPSOOptions()
    robust: bool = False
    sigma_per_component: bool = False
    alpha1: float = 0.5


def _check_method(method: str) -> None:
    if method not in METHODS:
        raise TrusbotError(f"unknown method '{method}'; expected one of {', '.join(METHODS)}")


def _finish(method, fitness, kind, x, seconds, nfev, nit, scale, *, fit=None, history=(),
            message="", success=True, tracker_sigma_mm: float | None = None) -> CalibrationResult:
    """The result object of any method: errors at zero and at ``x``, observability, warnings."""
    names = kind.NAMES
    x = np.asarray(x, float)
    params = kind.from_array(x)
    f0, f1 = fitness(np.stack([np.zeros(len(names)), x]))
    if not (np.isfinite(f0) and np.isfinite(f1) and np.all(np.isfinite(x))):
        # the readers refuse non-physical measurements; this is the last line of defence
        raise TrusbotError(f"{method}: the fitness is not finite (initial {float(f0):g}, final "
                           f"{float(f1):g} mm²): the measurements or the model are not physical; "
                           "no result")
    obs = observability(fitness.jacobian(x), scale, names)
    warnings = []
    warning = obs.warning()
    if warning:
        warnings.append(warning)
    if isinstance(params, StageErrors) and params.max_length_error_mm() > PHYSICAL_LENGTH_LIMIT_MM:
        warnings.append(
            f"unphysical: a length error is {params.max_length_error_mm():.1f} mm "
            f"(> {PHYSICAL_LENGTH_LIMIT_MM:.0f} mm); the fit has slid along the valley where "
            "δθ2 − δθ1, δr, δd1 and δd2 trade against each other, so these values only fit "
            "this data set (as the paper's traditional PSO, Tables 2–3). Prefer map or infopso.")
    rep = covariance_report(fit.cov, names) if fit is not None else None
    return CalibrationResult(x=x, fun=float(f1), nfev=int(nfev), nit=int(nit), success=bool(success),
                             message=message, method=method, parameters=params,
                             initial_error_mm=average_error_mm(f0), average_error_mm=average_error_mm(f1),
                             seconds=seconds, observability=obs, history=list(history),
                             warnings=warnings, std=rep.std if rep else None,
                             correlation=rep.correlation if rep else None,
                             residual_sigma_mm=float(fit.sigma) if fit is not None else None,
                             residual_dof=float(fit.dof) if fit is not None else None,
                             tracker_sigma_mm=tracker_sigma_mm if fit is not None else None,
                             covariance=np.asarray(fit.cov, float).tolist() if fit is not None else None)


def _swarm_or_least_squares(method, fitness, kind, bounds, scale, options, rng, progress):
    """The methods every calibration step shares: one PSO over all parameters, LM, MAP.

    (For the assembly, ``infopso`` is that single PSO: its six offsets share one informative value.)
    """
    if method in ("pso", "infopso"):
        t0 = time.perf_counter()
        cap = options.pso.max_iter
        res = pso(fitness, bounds, options=options.pso, rng=rng,
                  callback=(lambda r: progress(r.nit, cap)) if progress else None)
        return _finish(method, fitness, kind, res.x, time.perf_counter() - t0, res.nfev, res.nit, scale,
                       history=res.history.tolist(), message=res.message, success=res.success)
    fit = fit_lm(fitness, x_scale=scale) if method == "lm" else fit_map(
        fitness, scale, tracker_sigma_mm=options.tracker_sigma_mm, robust=options.robust,
        sigma_per_component=options.sigma_per_component)
    return _finish(method, fitness, kind, fit.x, fit.seconds, fit.nfev, fit.nit, scale, fit=fit,
                   message=fit.message, success=fit.success, tracker_sigma_mm=options.tracker_sigma_mm)


@lru_cache(maxsize=8)
def _infopso_groups(geometry: StageGeometry) -> tuple[tuple[int, ...], ...]:
    """Parameter indices grouped by the informative values' orders of magnitude."""
    values = informative_values(geometry).maximum
    return tuple(tuple(StageErrors.NAMES.index(n) for n in g) for g in groups_by_magnitude(values))


def calibrate_stage(data: StageData, method: str = "infopso", *,
                    geometry: StageGeometry = StageGeometry(), rng: RNGLike = 0,
                    options: CalibrationOptions = CalibrationOptions(),
                    progress: Progress | None = None) -> CalibrationResult:
    """Identify the seven errors of one stage (paper eq. 7).

    Parameters
    ----------
    data : StageData
    method : {"infopso", "pso", "lm", "map"}
    geometry : StageGeometry
    rng : int, numpy.random.Generator or None
        The random stream of the stochastic methods (:mod:`trusbot.randomness`): the same
        seed gives the same result; ``rng=N`` is ``rng=np.random.default_rng(N)``.
    options : CalibrationOptions
    progress : callable, optional
        ``progress(done, total)`` after each PSO iteration (of at most ``max_iter``) or
        InfoPSO step (of at most ``max_sweeps`` × groups) (:mod:`trusbot.progress`).

    Returns
    -------
    CalibrationResult
    """
    _check_method(method)
    fitness = StageFitness(data, geometry)
    scale = options.tolerances.stage_sd()
    rng = as_generator(rng)
    if method != "infopso":
        return _swarm_or_least_squares(method, fitness, StageErrors, stage_bounds(geometry), scale,
                                       options, rng, progress)
    groups = _infopso_groups(geometry)
    cap = options.infopso.max_sweeps * len(groups)
    res = infopso(fitness, groups, stage_bounds(geometry), scale, options=options.infopso,
                  rng=rng, callback=(lambda r: progress(len(r.steps), cap)) if progress else None)
    names = StageErrors.NAMES
    shown = " → ".join("{" + ", ".join(names[i] for i in g) + "}" for g in groups)
    msg = (f"{res.nit} sweeps over groups {shown}; "
           + ("converged" if res.success else "stopped at the sweep cap"))
    return _finish(method, fitness, StageErrors, res.x, res.seconds, res.nfev, res.nit, scale,
                   history=res.history, message=msg, success=res.success)


def calibrate_assembly(data: AssemblyData, stages: Calibration, method: str = "infopso", *,
                       geometry: RobotGeometry = RobotGeometry(), rng: RNGLike = 0,
                       options: CalibrationOptions = CalibrationOptions(),
                       progress: Progress | None = None) -> CalibrationResult:
    """Identify the six assembly offsets with the stage errors fixed (paper eq. 8).

    The six offsets share one informative value (1.0), so InfoPSO is a single PSO
    step here, as in the paper. The arguments are :func:`calibrate_stage`'s (``progress``
    counts PSO iterations).
    """
    _check_method(method)
    fitness = AssemblyFitness(data, geometry, stages, alpha1=options.alpha1)
    return _swarm_or_least_squares(method, fitness, AssemblyErrors,
                                   assembly_bounds(), options.tolerances.assembly_sd(), options,
                                   as_generator(rng), progress)
