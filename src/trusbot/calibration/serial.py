"""Serial calibration of the probe manipulator and the needle driver.

The paper only says that the two serial parts "can be calibrated by the DH method and least
squares". We use the error models of :class:`~trusbot.params.ProbeErrors` (9 parameters) and
:class:`~trusbot.params.NeedleErrors` (6): small deviations of a nominal product of
exponentials (a revolute and a prismatic joint), each parameter with one physical meaning and a
manufacturing tolerance, which DH parameters would not give for two coaxial joints (DH is
singular for parallel axes). Residuals are model minus tracker reading, mm:

- **probe**: the marker's three coordinates in the probe frame {P} are fitted as nuisance
  parameters beside the nine probe errors;
- **needle**, on the measured guide line of each pose (files with the guide columns, the twin's
  protocol) or on the positioner model (files without them).

The residuals are :mod:`.serial_fitness`'s. Identifiability is computed, not asserted
(:mod:`.serial_identifiability`): ``lm`` then fits the identifiable set only and holds the others
at 0; ``map`` fits all with the tolerance priors, and the unidentifiable ones keep their prior
(mean 0, posterior sd = prior sd, reported as computed). The marker's prior is flat: nothing but
the data says where it is. On the positioner model the leave-one-pose-out standard deviations
(:func:`pose_jackknife_std`, :mod:`.jackknife`) see the pose errors the model sd assume away.

The fitting is :func:`~trusbot.calibration.least_squares.fit_lm` and
:func:`~trusbot.calibration.least_squares.fit_map` (the stage calibration's), on the
analytic Jacobians of :mod:`trusbot.kinematics.probe` and :mod:`trusbot.kinematics.needle`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError, TrusbotError, check_choice
from ..io.measurements import NeedleData, ProbeData
from ..params import Calibration, NeedleErrors, ProbeErrors, RobotGeometry
from ..protocols import DEFAULT_MARKER_MM
from .calibrate import CalibrationOptions
from .fitness import average_error_mm
from .identifiability import covariance_report
from .jackknife import leave_one_group_out_std, positioner_pose_groups
from .least_squares import LSFit, fit_lm, fit_map
from .result import SERIAL_METHODS, CalibrationResult, check_method
from .serial_fitness import MARKER_NAMES, GuideNeedleFitness, NeedleFitness, ProbeFitness, guide_pose_groups
from .serial_identifiability import Identifiability, identifiability, probe_scale

__all__ = ["SERIAL_METHODS", "UNMODELED_FACTOR", "NEEDLE_REFERENCES", "SerialCalibrationResult",
           "calibrate_probe", "calibrate_needle", "pose_jackknife_std"]

#: A fit whose residual σ exceeds this many times the tracker's σ warns that the model misses
#: an effect (its standard deviations then understate the uncertainty).
UNMODELED_FACTOR = 5.0
#: What the needle calibration refers the tip to (``reference`` of :func:`calibrate_needle`).
NEEDLE_REFERENCES = ("auto", "guide", "positioner")


@dataclass(frozen=True)
class SerialCalibrationResult(CalibrationResult):
    """A :class:`CalibrationResult` of the probe or the needle driver, with what it could not see.

    ``x`` holds all the part's parameters; ``std`` and ``correlation`` are over :attr:`fitted`
    (``lm``: the identifiable set; ``map``: all); ``covariance`` (p × p, for the error budget) is
    given only when every parameter of the part was estimated (``map``, or ``lm`` with nothing
    held). Nuisance parameters (the probe's marker) are reported apart.

    Attributes
    ----------
    part : {"probe", "needle"}
        Which serial part.
    fitted : tuple of str
        The parameters estimated (``lm``: the identifiable set; ``map``: all).
    identifiability : Identifiability or None
        At the result, for these measurements.
    held : list of dict
        The parameters the data cannot determine: ``parameter``, the value it was given
        (``value``: 0, held by ``lm``, or its prior mean kept by ``map``), ``prior_sd`` and
        (``map``) ``posterior_sd`` with their ratio.
    nuisance : dict of str to float
        The marker's fitted position in {P}, mm (probe only).
    nuisance_std : dict of str to float or None
        Their standard deviations, mm.
    pose_jackknife_std : dict of str to float or None
        Needle on the positioner model: leave-one-pose-out standard deviations
        (:func:`pose_jackknife_std`), which see errors common to the readings of a positioner
        pose that ``std`` assumes away.
    reference : {"guide", "positioner"} or None
        Needle: what the tip was referred to (the measured guide line of each pose, or T1 and
        T2 of the positioner model); None for the probe.
    guide_poses : int or None
        Needle on the measured guide: the number of guide lines (poses) fitted.
    """

    part: str = "probe"
    fitted: tuple[str, ...] = ()
    identifiability: Identifiability | None = None
    held: list = field(default_factory=list)
    nuisance: dict = field(default_factory=dict)
    nuisance_std: dict | None = None
    pose_jackknife_std: dict | None = None
    reference: str | None = None
    guide_poses: int | None = None

    def to_dict(self) -> dict:
        """JSON form: :meth:`CalibrationResult.to_dict` and the serial fields.

        Returns
        -------
        dict
            Adds ``part``, ``fitted``, ``held``, and where present ``identifiability``,
            ``nuisance`` (mm) with ``nuisance_std``, ``pose_jackknife_std``, ``reference``,
            ``guide_poses``.
        """
        out = super().to_dict()
        out["part"] = self.part
        out["fitted"] = list(self.fitted)
        out["held"] = self.held
        if self.identifiability is not None:
            out["identifiability"] = self.identifiability.to_dict()
        if self.nuisance:
            out["nuisance"] = dict(self.nuisance)
            if self.nuisance_std is not None:
                out["nuisance_std"] = dict(self.nuisance_std)
        if self.pose_jackknife_std is not None:
            out["pose_jackknife_std"] = dict(self.pose_jackknife_std)
        if self.reference is not None:
            out["reference"] = self.reference
        if self.guide_poses is not None:
            out["guide_poses"] = self.guide_poses
        return out


def _solve(method: str, make_fitness, names: tuple[str, ...], scale: np.ndarray,
           prior_sd: np.ndarray, candidates: tuple[str, ...], options: CalibrationOptions
           ) -> tuple[LSFit, np.ndarray, Identifiability, Identifiability]:
    """Identifiability at the nominal model, the fit, identifiability at the result.

    Returns the solver's fit, the full parameter vector at the result, and the two analyses
    (the held set comes from the first: it is decided before fitting).
    """
    everything = make_fitness(None, None)
    before = identifiability(everything.full_jacobian(np.zeros(len(names))), scale, names, candidates)
    if method == "lm":
        free = np.array([names.index(n) for n in before.identifiable])
        fitness = make_fitness(free, None)
        fit = fit_lm(fitness, x_scale=scale[free])
        fit = _with_held_uncertainty(fit, everything.full_jacobian(fitness.full(fit.x)), free, prior_sd)
    else:
        free = np.arange(len(names))
        fitness = everything
        fit = fit_map(fitness, prior_sd, tracker_sigma_mm=options.tracker_sigma_mm,
                      robust=options.robust, sigma_per_component=options.sigma_per_component)
    x_all = fitness.full(fit.x)
    after = identifiability(everything.full_jacobian(x_all), scale, names, candidates)
    if not np.all(np.isfinite(x_all)):
        raise TrusbotError(f"{method}: the fit is not finite; the measurements are not of this model")
    return fit, x_all, before, after


def _with_held_uncertainty(fit: LSFit, J_all: np.ndarray, free: np.ndarray, prior_sd: np.ndarray) -> LSFit:
    """``lm``'s covariance with the held parameters' uncertainty in it.

    lm holds the parameters the data cannot see at 0 and fits the others; their covariance
    σ̂² (J_fᵀ J_f)⁻¹ is then conditional on the held values being exactly 0. They are not (they
    are somewhere within their tolerances), and where they trade with a fitted one (the probe's
    ``ds`` with the axis offsets ``dc_x``, ``dc_y``) the estimate moves with them:
    x̂_f = x_f + B x_h, B = −(J_fᵀ J_f)⁻¹ J_fᵀ J_h. So the reported covariance is
    σ̂² (J_fᵀ J_f)⁻¹ + B diag(s_h²) Bᵀ, s_h the held parameters' prior sd (the tolerances).
    """
    J = np.asarray(J_all, float).reshape(-1, J_all.shape[-1])
    held = np.setdiff1d(np.arange(J.shape[1]), free)
    held = held[np.isfinite(prior_sd[held])]
    if held.size == 0:
        return fit
    B = -np.linalg.pinv(J[:, free]) @ J[:, held]
    cov = np.asarray(fit.cov, float) + B @ np.diag(prior_sd[held] ** 2) @ B.T
    return dataclasses.replace(fit, cov=cov)


def _result(part: str, method: str, fit: LSFit, fitness_all, x_all: np.ndarray, names, n_part: int,
            kind, before: Identifiability, after: Identifiability, prior_sd: np.ndarray,
            nuisance_names: tuple[str, ...] = (), nuisance_origin: np.ndarray | None = None,
            tracker_sigma_mm: float = 0.015, unmodeled_hint: str | None = None) -> SerialCalibrationResult:
    fitted = before.identifiable if method == "lm" else names
    fitted_part = tuple(n for n in fitted if n in names[:n_part])
    cov = np.asarray(fit.cov, float)  # over ``fitted``
    rep = covariance_report(cov, tuple(fitted))
    part_idx = [fitted.index(n) for n in fitted_part]
    cov_part = cov[np.ix_(part_idx, part_idx)]
    part_rep = covariance_report(cov_part, fitted_part)
    f0, f1 = fitness_all(np.stack([np.zeros(len(names)), x_all]))
    held = []
    for item in before.not_identifiable:
        n = item["parameter"]
        k = names.index(n)
        entry = {"parameter": n, "value": float(x_all[k]), "prior_sd": float(prior_sd[k]),
                 "trades_with": item["trades_with"]}
        if method == "map":
            post = rep.std[n]
            entry.update(posterior_sd=post, posterior_over_prior_sd=post / float(prior_sd[k]))
            entry["note"] = ("not identifiable: map keeps its prior (mean 0); its posterior sd "
                             f"equals the prior sd (ratio {post / float(prior_sd[k]):.6f})")
        else:
            entry["note"] = ("not identifiable: lm holds it at 0 and fits the identifiable set; their standard "
                             "deviations include its prior sd (what holding it at 0 costs them)")
        held.append(entry)
    warnings = []
    unseen = before.warning()
    if unseen:
        warnings.append(unseen + (
            "; lm holds them at 0" if method == "lm" else
            "; map keeps them at their prior (posterior sd = prior sd)"))
    weak = after.fitted_observability.warning()
    if weak:
        warnings.append(weak)
    if fit.sigma > UNMODELED_FACTOR * tracker_sigma_mm:
        warnings.append(
            f"the residuals (σ̂ = {fit.sigma:.3g} mm per axis) are {fit.sigma / tracker_sigma_mm:.0f}× the "
            f"tracker's σ ({tracker_sigma_mm:g} mm): the model misses an effect"
            + (unmodeled_hint or "") + "; the standard deviations assume independent readings and "
            "understate the uncertainty")
    nuisance, nuisance_std = {}, None
    if nuisance_names:
        origin = np.zeros(len(nuisance_names)) if nuisance_origin is None else nuisance_origin
        nuisance = {n: float(origin[i] + x_all[n_part + i]) for i, n in enumerate(nuisance_names)}
        nuisance_std = {n: rep.std[n] for n in nuisance_names if n in rep.std}
    return SerialCalibrationResult(
        x=x_all[:n_part].copy(), fun=float(f1), nfev=int(fit.nfev), nit=int(fit.nit),
        success=bool(fit.success), message=fit.message, method=method,
        parameters=kind.from_array(x_all[:n_part]), initial_error_mm=average_error_mm(f0),
        average_error_mm=average_error_mm(f1), seconds=fit.seconds, std=part_rep.std,
        correlation=part_rep.correlation,
        covariance=cov_part.tolist() if len(fitted_part) == n_part else None,
        observability=after.fitted_observability, residual_sigma_mm=float(fit.sigma),
        warnings=warnings, part=part, fitted=fitted_part, identifiability=after, held=held,
        nuisance=nuisance, nuisance_std=nuisance_std)


def calibrate_probe(data: ProbeData, method: str = "map", *, geometry: RobotGeometry = RobotGeometry(),
                    marker_mm=DEFAULT_MARKER_MM, options: CalibrationOptions = CalibrationOptions()
                    ) -> SerialCalibrationResult:
    """Identify the probe manipulator's errors from tracker readings of a marker on the probe.

    Parameters
    ----------
    data : ProbeData
        Probe joints (M, 2) and marker readings (M, 3), base frame.
    method : {"lm", "map"}
        ``lm``: least squares of the identifiable set from the nominal model (the others held
        at 0); ``map``: all nine errors with the tolerance priors
        (``options.tolerances.probe_sd()``), the marker with a flat prior.
    geometry : RobotGeometry
        Its probe geometry is the nominal model.
    marker_mm : (3,) array_like
        Nominal marker position in {P}, mm (where it was meant to be mounted; only a start).
    options : CalibrationOptions
        ``tolerances.probe_sd()`` are MAP's prior and the identifiability scale;
        ``tracker_sigma_mm``, ``robust``, ``sigma_per_component`` as for the stages.

    Returns
    -------
    SerialCalibrationResult
        ``initial_error_mm`` is that of the nominal probe model with the marker where the data
        put it (what the probe errors cost, not the mounting error);
        ``parameters`` a :class:`~trusbot.params.ProbeErrors`; ``nuisance`` the marker's fitted
        position in {P}; ``held`` the unidentifiable zero offsets (``dalpha``, ``ds`` for marker
        data, found by :func:`identifiability`).

    Raises
    ------
    ConfigError
        An unknown method, or a marker position that is not three finite numbers.
    TrusbotError
        A fit that is not finite.
    """
    check_method(method, serial=True)
    marker = np.asarray(marker_mm, float).reshape(3)
    if not np.all(np.isfinite(marker)):
        raise ConfigError(f"marker position {marker_mm!r} must be three finite numbers in mm")
    names = ProbeFitness.names
    scale = probe_scale(options)
    prior = np.concatenate([options.tolerances.probe_sd(), np.full(3, np.inf)])
    # Where the marker is, first: the residuals are linear in it (R·m + o), so least squares of
    # the marker alone (nominal probe) finds it from any nominal guess. The identifiability
    # analysis is made there: at a guess far off (on the axis, m = 0) the axis tilt would look
    # unidentifiable, which it is not for the marker the data were taken with.
    marker = marker + fit_lm(ProbeFitness(data, geometry.probe, marker, free=np.arange(9, 12))).x

    def make(free, fixed):
        return ProbeFitness(data, geometry.probe, marker, free, fixed)
    fit, x_all, before, after = _solve(method, make, names, scale, prior, ProbeErrors.NAMES, options)
    return _result("probe", method, fit, make(None, None), x_all, names, 9, ProbeErrors, before, after,
                   scale, MARKER_NAMES, marker, tracker_sigma_mm=options.tracker_sigma_mm)


def calibrate_needle(data: NeedleData, calibration: Calibration | None = None, method: str = "map", *,
                     geometry: RobotGeometry = RobotGeometry(),
                     options: CalibrationOptions = CalibrationOptions(),
                     reference: str = "auto") -> SerialCalibrationResult:
    """Identify the needle driver's six errors from tracker readings of the needle tip.

    Parameters
    ----------
    data : NeedleData
        Positioner and needle joints, tip readings (base frame), and (the twin's protocol,
        files with the guide columns) the measured guide line of each pose.
    calibration : Calibration, optional
        The calibrated positioner (stage and assembly errors) that gives T1 and T2 on the
        positioner-model reference; not used on the measured guide line.
    method : {"lm", "map"}
        ``lm``: least squares of the identifiable set (the others held at 0); ``map``: all
        six with the tolerance priors.
    geometry : RobotGeometry
        The designed geometry of the positioner model (not used on the measured guide line).
    options : CalibrationOptions
        ``tolerances.needle_sd()`` are MAP's prior and the identifiability scale.
    reference : {"auto", "guide", "positioner"}
        What the tip is referred to: ``guide`` the measured guide line of each pose
        (:class:`GuideNeedleFitness`), ``positioner`` T1, T2 of ``calibration`` at the joints
        (:class:`NeedleFitness`); ``auto`` (default) the guide when ``data`` has it.

    Returns
    -------
    SerialCalibrationResult
        ``parameters`` a :class:`~trusbot.params.NeedleErrors`; ``reference`` says which was
        used. On the positioner model also ``pose_jackknife_std``; on the measured guide line
        none: the pose errors it sees cancel there, and the guide's own noise is in ``std``.

    Raises
    ------
    ConfigError
        An unknown method or reference; ``reference="guide"`` on data without guide columns.
    TrusbotError
        A fit that is not finite, or a positioner calibration undefined at a pose.
    """
    check_method(method, serial=True)
    check_choice("needle reference", reference, NEEDLE_REFERENCES)
    if reference == "guide" or (reference == "auto" and data.has_guide):
        return _calibrate_needle_on_guide(data, method, options)
    names = NeedleFitness.names
    sd = options.tolerances.needle_sd()

    def make(free, fixed):
        return NeedleFitness(data, geometry, calibration, free, fixed)
    fit, x_all, before, after = _solve(method, make, names, sd, sd, names, options)
    hint = (" (for the needle on the positioner model, pose errors of the positioner that T1 and T2 do not "
            "model, common to every reading of a pose: see the leave-one-pose-out pose_jackknife_std, or "
            "measure the guide line at each pose)")
    result = _result("needle", method, fit, make(None, None), x_all, names, 6, NeedleErrors, before, after,
                     sd, tracker_sigma_mm=options.tracker_sigma_mm, unmodeled_hint=hint)
    result = dataclasses.replace(result, reference="positioner")
    jackknife = pose_jackknife_std(data, calibration, method, geometry=geometry, options=options,
                                   reference="positioner")
    if jackknife is None:
        return result
    return dataclasses.replace(result, pose_jackknife_std=jackknife)


def _calibrate_needle_on_guide(data: NeedleData, method: str, options: CalibrationOptions
                               ) -> SerialCalibrationResult:
    """:func:`calibrate_needle` on the measured guide line (:class:`GuideNeedleFitness`).

    Identifiability is that of the six needle errors' columns of the tip rows: the guide's own
    rows are the identity on its parameters, so a null direction of the whole Jacobian is one of
    these columns alone. ``std`` and ``covariance`` are the needle block of the joint
    covariance (the guide's noise, common to a pose's readings, included).
    """
    names = NeedleErrors.NAMES
    sd = options.tolerances.needle_sd()
    everything = GuideNeedleFitness(data)
    n, p = len(everything), everything.n_all
    nuisance_scale = np.full(p - 6, options.tracker_sigma_mm)

    def tip_block(x_all: np.ndarray) -> np.ndarray:
        return everything.full_jacobian(x_all)[:n, :, 0:6]
    before = identifiability(tip_block(np.zeros(p)), sd, names)
    if method == "lm":
        free = np.concatenate([[names.index(m) for m in before.identifiable], np.arange(6, p)]).astype(int)
        fitness = GuideNeedleFitness(data, free=free)
        fit = fit_lm(fitness, x_scale=np.concatenate([sd, nuisance_scale])[free])
    else:
        fitness = everything
        fit = fit_map(fitness, np.concatenate([sd, np.full(p - 6, np.inf)]),
                      tracker_sigma_mm=options.tracker_sigma_mm, robust=options.robust,
                      sigma_per_component=options.sigma_per_component)
    x_all = fitness.full(fit.x)
    if not np.all(np.isfinite(x_all)):
        raise TrusbotError(f"{method}: the fit is not finite; the measurements are not of this model")
    after = identifiability(tip_block(x_all), sd, names)
    m = len(before.identifiable) if method == "lm" else 6
    needle_fit = dataclasses.replace(fit, cov=np.asarray(fit.cov, float)[:m, :m])
    # the tip's average error at the needle errors, the guide lines where the fit put them
    on_guide = GuideNeedleFitness(data, free=np.arange(6), fixed=x_all)
    hint = (" (on the measured guide line: the tip moves otherwise than the six needle errors say, e.g. a "
            "bending needle, or the guide readings are not of the pose's guide line)")
    result = _result("needle", method, needle_fit, on_guide, x_all[:6], names, 6, NeedleErrors, before, after,
                     sd, tracker_sigma_mm=options.tracker_sigma_mm, unmodeled_hint=hint)
    return dataclasses.replace(result, reference="guide", guide_poses=everything.n_poses)


def pose_jackknife_std(data: NeedleData, calibration: Calibration | None = None, method: str = "map", *,
                       geometry: RobotGeometry = RobotGeometry(),
                       options: CalibrationOptions = CalibrationOptions(),
                       reference: str = "positioner") -> dict[str, float] | None:
    """Leave-one-pose-out (jackknife) standard deviations of the needle errors.

    On the positioner model (``reference="positioner"``, the default here) the readings of
    one positioner pose share that pose's error of T1 and T2 (sag, backlash, repeatability the
    positioner model does not hold), so they are not independent, and the model-based ``std``
    understates the uncertainty when such errors are present. Refitting with each pose left
    out in turn (:func:`~trusbot.calibration.jackknife.leave_one_group_out_std`) sees them.
    With few poses it is itself uncertain (7 poses: ±30 %). ``reference`` as
    :func:`calibrate_needle` (poses are then the measured guide lines): a check of its ``std``.

    Parameters
    ----------
    data : NeedleData
        As :func:`calibrate_needle`; poses are rows with the same positioner joints (to 1e-6 rad).
    calibration : Calibration, optional
        The calibrated positioner (positioner reference).
    method : {"lm", "map"}
        The method of every refit (not checked here).
    geometry : RobotGeometry
        The designed geometry of the positioner model.
    options : CalibrationOptions
        As :func:`calibrate_needle`.
    reference : {"auto", "guide", "positioner"}
        As :func:`calibrate_needle` (any other value is taken as ``"positioner"``).

    Returns
    -------
    dict of str to float, or None
        sd per needle error (``NeedleErrors.NAMES``, its units); None with fewer than four poses.
    """
    on_guide = reference == "guide" or (reference == "auto" and data.has_guide)
    groups = guide_pose_groups(data) if on_guide else positioner_pose_groups(data.positioner)
    sd = options.tolerances.needle_sd()

    def refit(keep: np.ndarray) -> np.ndarray:
        sub = data.subset(keep)
        if on_guide:
            return _calibrate_needle_on_guide(sub, method, options).x

        def make(free, fixed):
            return NeedleFitness(sub, geometry, calibration, free, fixed)
        return _solve(method, make, NeedleFitness.names, sd, sd, NeedleFitness.names, options)[1]
    std = leave_one_group_out_std(groups, refit)
    if std is None:
        return None
    return {n: float(v) for n, v in zip(NeedleErrors.NAMES, std)}
