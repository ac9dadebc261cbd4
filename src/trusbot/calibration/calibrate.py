"""One entry point per calibration step: a stage (eq. 7), the assembly (eq. 8).

Methods: ``infopso`` (the paper's), ``pso`` (the paper's "traditional PSO", all
parameters at once), ``lm`` (least squares from zero) and ``map`` (least squares
with tolerance priors and a data-estimated residual scale). All report the same
:class:`CalibrationResult`; the LS methods add standard deviations and
correlations, and every method reports the observability of its poses.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from ..errors import TrusbotError, check_choice
from ..io.measurements import AssemblyData, StageData
from ..params import AssemblyErrors, Calibration, RobotGeometry, StageErrors, StageGeometry
from ..progress import Progress
from ..randomness import RNGLike, as_generator
from ..kinematics.compliance import compliance_of, without_compliance
from .compliance import (MODELS, CompliantStage, StageComplianceFitness, compliance_prior_sd, cross_validate,
                         lack_of_fit, replicate_groups)
from .fitness import AssemblyFitness, StageFitness, average_error_mm
from .identifiability import covariance_report, observability
from .infopso import InfoPSOOptions, infopso
from .informative import groups_by_magnitude, informative_values
from .least_squares import fit_lm, fit_map
from ..tolerances import PHYSICAL_LENGTH_LIMIT_MM, ManufacturingTolerances
from .pso import PSOOptions, pso
from .result import CalibrationResult, check_method

__all__ = ["MODELS", "CalibrationOptions", "calibrate_stage", "calibrate_assembly",
           "stage_bounds", "assembly_bounds"]


def stage_bounds(geometry: StageGeometry = StageGeometry()) -> tuple[np.ndarray, np.ndarray]:
    """The PSO search box of the stage errors (rad, mm).

    Wide on purpose — the paper's traditional PSO returned δr ≈ 59 mm, so its box
    held that — and cut so that no length becomes shorter than 40 % of its design.

    Parameters
    ----------
    geometry : StageGeometry
        The designed r, d1, d2 (mm) that set the lower length bounds.

    Returns
    -------
    lower, upper : ndarray, shape (7,)
        ``StageErrors.NAMES`` order: δθ1, δθ2 within ±0.2 rad; δr, δd1, δd2 from −0.6 × the
        designed length to +60 mm; δx, δy within ±10 mm.
    """
    lower = np.array([-0.2, -0.2, -0.6 * geometry.r_mm, -0.6 * geometry.d1_mm,
                      -0.6 * geometry.d2_mm, -10.0, -10.0])
    upper = np.array([0.2, 0.2, 60.0, 60.0, 60.0, 10.0, 10.0])
    return lower, upper


def assembly_bounds() -> tuple[np.ndarray, np.ndarray]:
    """The PSO search box of the six assembly offsets, mm.

    Returns
    -------
    lower, upper : ndarray, shape (6,), mm
        ``AssemblyErrors.NAMES`` order: ±10 mm in x and y, ±20 mm in z, for both stage ends.
    """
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
        InfoPSO's sweeps and its per-group swarm.
    robust : bool
        MAP with a soft-ℓ1 loss.
    sigma_per_component : bool
        MAP with one residual scale per residual component (x, y, z): its covariance
        then follows anisotropic scatter (:func:`~trusbot.calibration.least_squares.fit_map`).
    alpha1 : float
        Weight of the tip in eq. (8).
    folds : int
        K of the cross-validation of ``model="auto"``.
    """

    tolerances: ManufacturingTolerances = field(default_factory=ManufacturingTolerances)
    tracker_sigma_mm: float = 0.015
    pso: PSOOptions = PSOOptions(n_particles=60, max_iter=600, patience=40)
    infopso: InfoPSOOptions = InfoPSOOptions()
    robust: bool = False
    sigma_per_component: bool = False
    alpha1: float = 0.5
    folds: int = 5


def _check_model(model: str, method: str) -> None:
    check_choice("model", model, MODELS)
    if model == "compliance" and method in ("pso", "infopso"):
        raise TrusbotError(f"--model compliance is fitted by lm or map; {method} stays kinematic "
                           "(its groups are the paper's seven errors): use --method map or lm")


def _ls_method(method: str) -> str:
    """The least-squares method a model comparison uses: the requested one, or map for the swarms."""
    return method if method in ("lm", "map") else "map"


def _least_squares(method: str, fitness, scale: np.ndarray, options: CalibrationOptions):
    if method == "lm":
        return fit_lm(fitness, x_scale=scale)
    # the compliance model's weak c_asym makes 1e-12 grind (1000 Jacobians for nothing a sd sees)
    tol = 1e-8 if isinstance(fitness, StageComplianceFitness) else 1e-12
    return fit_map(fitness, scale, tracker_sigma_mm=options.tracker_sigma_mm, robust=options.robust,
                   sigma_per_component=options.sigma_per_component, tol=tol)


def _with_lack_of_fit(result: CalibrationResult, residuals: np.ndarray, groups: np.ndarray,
                      n_params: int, **changes) -> CalibrationResult:
    lof = lack_of_fit(residuals, groups, n_params)
    warnings = list(result.warnings)
    if lof is not None and lof.systematic:
        warnings.append(f"lack of fit: {lof.describe()}")
    return dataclasses.replace(result, lack_of_fit=lof, warnings=warnings, **changes)


def _stage_model(data: StageData, model: str, method: str, geometry: StageGeometry,
                 options: CalibrationOptions):
    """(fitness, parameter kind, scale) of a stage model."""
    if model == "compliance":
        return (StageComplianceFitness(data, geometry), CompliantStage,
                np.concatenate([options.tolerances.stage_sd(), compliance_prior_sd()]))
    return StageFitness(data, geometry), StageErrors, options.tolerances.stage_sd()


def _stage_cross_validation(data: StageData, geometry: StageGeometry, method: str,
                            options: CalibrationOptions, groups: np.ndarray):
    def fit_predict(model, train, test):
        fitness, _, scale = _stage_model(data.subset(train), model, method, geometry, options)
        x = _least_squares(method, fitness, scale, options).x
        held, _, _ = _stage_model(data.subset(test), model, method, geometry, options)
        return held.residuals(x)
    return cross_validate(fit_predict, groups, k=options.folds)


def _rows(data: AssemblyData, rows: np.ndarray) -> AssemblyData:
    """Some rows of assembly measurements (a cross-validation fold)."""
    return AssemblyData(data.joints[rows], data.ins_mm[rows], data.tip_mm[rows],
                        {k: [v[i] for i in rows] for k, v in data.extra.items()}, dict(data.tags))


def _calibrate_stage_compliance(data: StageData, method: str, geometry: StageGeometry,
                                options: CalibrationOptions) -> CalibrationResult:
    """The ten-parameter fit (seven errors and the compliance) by lm or map."""
    fitness, kind, scale = _stage_model(data, "compliance", method, geometry, options)
    fit = _least_squares(method, fitness, scale, options)
    result = _finish(method, fitness, kind, fit.x, fit.seconds, fit.nfev, fit.nit, scale, fit=fit,
                     message=fit.message, success=fit.success, tracker_sigma_mm=options.tracker_sigma_mm)
    _, compliance = CompliantStage.split(fit.x)
    warnings = list(result.warnings)
    if abs(fit.x[9]) > 0.95:
        warnings.append(f"c_asym = {fit.x[9]:.3f} is beyond ±0.95 (one drive without compliance): "
                        "clipped; the data barely determine it")
    return dataclasses.replace(result, compliance=compliance, model="compliance", warnings=warnings)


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
                             residual_components_mm=(None if fit is None or fit.component_sigma_mm is None
                                                     else [float(v) for v in fit.component_sigma_mm]),
                             covariance=np.asarray(fit.cov, float).tolist() if fit is not None else None)


def _swarm_or_least_squares(method, fitness, kind, bounds, scale, options, rng, progress, *,
                            covariance_per_component: bool = False):
    """The methods every calibration step shares: one PSO over all parameters, LM, MAP.

    (For the assembly, ``infopso`` is that single PSO: its six offsets share one informative value.)
    ``covariance_per_component``: MAP's covariance from each residual component's own scale
    (:func:`~trusbot.calibration.least_squares.fit_map`).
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
        sigma_per_component=options.sigma_per_component,
        covariance_per_component=covariance_per_component)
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
                    progress: Progress | None = None, model: str = "kinematic") -> CalibrationResult:
    """Identify the seven errors of one stage (paper eq. 7).

    Parameters
    ----------
    data : StageData
        Commanded joints (M, 2) rad and tracked stage ends (M, 2) mm, stage frame; an
        ``extra`` column naming the pose lets repeated poses give the lack of fit.
    method : {"infopso", "pso", "lm", "map"}
        The paper's InfoPSO, its traditional PSO (all seven at once), least squares from
        zero, or least squares with the tolerance priors (reports ``std`` and ``covariance``).
    geometry : StageGeometry
        The designed r, d1, d2 (mm) and Δ limits the errors are relative to.
    rng : int, numpy.random.Generator or None
        The random stream of the stochastic methods (:mod:`trusbot.randomness`): the same
        seed gives the same result; ``rng=N`` is ``rng=np.random.default_rng(N)``.
    options : CalibrationOptions
        Priors, tracker σ, the swarms' settings, the folds of ``model="auto"``.
    progress : callable, optional
        ``progress(done, total)`` after each PSO iteration (of at most ``max_iter``) or
        InfoPSO step (of at most ``max_sweeps`` × groups) (:mod:`trusbot.progress`).
    model : {"kinematic", "compliance", "auto"}
        The paper's seven errors; those and the load's compliance
        (:mod:`trusbot.calibration.compliance`, lm or map only: InfoPSO and PSO stay
        kinematic); or the one that predicts held-out poses better by grouped K-fold
        cross-validation (``options.folds``; with a swarm method the comparison and a chosen
        compliance model use map).

    Returns
    -------
    CalibrationResult
        ``parameters`` (:class:`~trusbot.params.StageErrors`, rad and mm), ``initial_error_mm``
        and ``average_error_mm`` (sqrt of eq. 7 at zero and at the fit, mm), ``seconds`` of
        solver time, the observability of the poses; ``std``, ``correlation``,
        ``covariance``, ``residual_sigma_mm`` for lm and map. With ``lack_of_fit`` when poses
        repeat, ``cross_validation`` for ``auto``, ``compliance`` for the compliance model.

    Raises
    ------
    ConfigError
        An unknown ``method`` or ``model`` (:func:`~trusbot.calibration.result.check_method`).
    TrusbotError
        ``model="compliance"`` with pso or infopso; a
        fitness that is not finite at zero or at the fit.
    """
    check_method(method)
    _check_model(model, method)
    replicates = replicate_groups(data.joints, data.extra)
    cv, reason = None, ""
    if model == "auto":
        cv = _stage_cross_validation(data, geometry, _ls_method(method), options, replicates)
        model, reason = cv.chosen, cv.reason
    if model == "compliance":
        result = _calibrate_stage_compliance(data, _ls_method(method), geometry, options)
        if method != result.method:
            reason += f"; {method} stays kinematic, so the compliance model was fitted by {result.method}"
        fitness = StageComplianceFitness(data, geometry)
        return _with_lack_of_fit(result, fitness.residuals(result.x), replicates, 10,
                                 cross_validation=cv, model_reason=reason)
    result = _calibrate_stage_kinematic(data, method, geometry, rng, options, progress)
    return _with_lack_of_fit(result, StageFitness(data, geometry).residuals(result.x), replicates, 7,
                             cross_validation=cv, model_reason=reason)


def _calibrate_stage_kinematic(data: StageData, method: str, geometry: StageGeometry, rng: RNGLike,
                               options: CalibrationOptions, progress: Progress | None) -> CalibrationResult:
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
                       progress: Progress | None = None, model: str = "kinematic") -> CalibrationResult:
    """Identify the six assembly offsets with the stage errors fixed (paper eq. 8).

    The six offsets share one informative value (1.0), so InfoPSO is a single PSO
    step here, as in the paper. The arguments are :func:`calibrate_stage`'s (``progress``
    counts PSO iterations). ``model``: ``kinematic`` fits the offsets on the rigid stages
    (a compliance in ``stages`` is set aside), ``compliance`` on the stages' deflected model
    (``stages`` must hold one), ``auto`` the one that predicts held-out tips better (grouped
    K-fold cross-validation). The result's ``model`` says which; the calibration to store it
    in is ``stages`` for ``compliance`` and ``without_compliance(stages)`` for ``kinematic``.

    Parameters
    ----------
    data : AssemblyData
        Positioner joints (N, 4) rad, tracked T2 (``ins_mm``) and tip point (``tip_mm``) (N, 3)
        mm, base frame.
    stages : Calibration
        The two stages' identified errors (and compliance), held fixed; its assembly part is
        ignored.
    method : {"infopso", "pso", "lm", "map"}
        As :func:`calibrate_stage` (infopso and pso are the same single PSO here).
    geometry : RobotGeometry
        The designed geometry: stage planes, and the tip distance l of eq. (4).
    rng : int, numpy.random.Generator or None
        The random stream of the swarm methods.
    options : CalibrationOptions
        Its ``alpha1`` weighs the tip in eq. (8); priors, tracker σ, swarm, folds.
    progress : callable, optional
        ``progress(done, total)`` after each PSO iteration.
    model : {"kinematic", "compliance", "auto"}
        See above.

    Returns
    -------
    CalibrationResult
        ``parameters`` (:class:`~trusbot.params.AssemblyErrors`, mm), the errors of eq. (8)
        (sqrt, mm) at zero and at the fit, ``model``; ``lack_of_fit`` when poses repeat,
        ``cross_validation`` for ``auto``.

    Raises
    ------
    ConfigError
        An unknown ``method`` or ``model``.
    TrusbotError
        ``compliance`` or ``auto`` on kinematic stages;
        stages whose model is undefined at a pose.
    """
    check_method(method)
    check_choice("model", model, MODELS)
    compliant = any(compliance_of(stages, n) is not None for n in ("top", "bottom"))
    if model != "kinematic" and not compliant:
        raise TrusbotError(f"--model {model} needs stage calibrations with the load's compliance "
                           "(calibrate stage --model compliance|auto); these stages are kinematic")
    replicates = replicate_groups(data.joints, data.extra)
    cv, reason = None, ""
    if model == "auto":
        ls = _ls_method(method)

        def fit_predict(m, train, test):
            base = stages if m == "compliance" else without_compliance(stages)
            fit = _least_squares(ls, AssemblyFitness(_rows(data, train), geometry, base, alpha1=options.alpha1),
                                 options.tolerances.assembly_sd(), options)
            tip, _ = AssemblyFitness(_rows(data, test), geometry, base, alpha1=options.alpha1).model(fit.x)
            return tip - _rows(data, test).tip_mm
        cv = cross_validate(fit_predict, replicates, k=options.folds)
        model, reason = cv.chosen, cv.reason
    base = stages if model == "compliance" else without_compliance(stages)
    fitness = AssemblyFitness(data, geometry, base, alpha1=options.alpha1)
    # the tip's error along the needle is the tracker's, its in-plane error the stages' scatter
    # through the needle's lever: one residual scale for all would spread the larger over the z offsets
    result = _swarm_or_least_squares(method, fitness, AssemblyErrors,
                                     assembly_bounds(), options.tolerances.assembly_sd(), options,
                                     as_generator(rng), progress, covariance_per_component=True)
    weights = fitness.residual_weights
    with np.errstate(divide="ignore", invalid="ignore"):
        residuals = fitness.residuals(result.x) / np.where(weights > 0, weights, np.inf)
    if model == "kinematic" and compliant:
        result = dataclasses.replace(result, warnings=[*result.warnings, (
            "the stages' compliance was set aside: the offsets were fitted on the rigid stages, so the "
            "calibration holds no compliance; --model compliance or auto keeps it")])
    return _with_lack_of_fit(result, residuals, replicates, 6, model=model, cross_validation=cv,
                             model_reason=reason)
