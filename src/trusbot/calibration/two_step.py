"""The paper's two-step calibration (Fig. 13): both stages, then the assembly."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..errors import check_choice
from ..io.measurements import AssemblyData, StageData
from ..kinematics.compliance import COMPLIANCE_META_KEY, StageCompliance
from ..params import STAGE_NAMES, AssemblyErrors, Calibration, NeedleErrors, ProbeErrors, RobotGeometry, StageErrors
from ..randomness import RNGLike, seed_from
from .calibrate import CalibrationOptions, calibrate_assembly, calibrate_stage
from .compliance import CompliantStage
from .result import CalibrationResult

__all__ = ["TwoStepResult", "calibrate_two_step", "calibration_from_results", "with_result"]


@dataclass
class TwoStepResult:
    """Outcome of :func:`calibrate_two_step`.

    Attributes
    ----------
    calibration : Calibration
        Both stages' and the assembly's errors, with their meta (:func:`calibration_from_results`).
    top, bottom : CalibrationResult
        The two stage steps (eq. 7).
    assembly : CalibrationResult
        The assembly step (eq. 8), on the two stages as identified.
    """

    calibration: Calibration
    top: CalibrationResult
    bottom: CalibrationResult
    assembly: CalibrationResult


def with_result(base: Calibration, part: str, result: CalibrationResult) -> Calibration:
    """``base`` with one part (``"top"``, ``"bottom"``, ``"assembly"``, ``"probe"`` or ``"needle"``)
    replaced by a result.

    The result's method, standard deviations, covariance and residual σ (with its degrees of
    freedom and the tracker's σ it was fitted with) are kept in ``meta["method"][part]``,
    ``meta["std"][part]``, ``meta["covariance"][part]``, ``meta["residual_sigma_mm"][part]``,
    ``meta["residual_dof"][part]`` and ``meta["tracker_sigma_mm"][part]`` (read back by
    :class:`trusbot.uncertainty.CalibrationUncertainty`); the other parts and their meta are
    left as they were.

    Parameters
    ----------
    base : Calibration
        The calibration to start from; not modified.
    part : str
        ``"top"``, ``"bottom"``, ``"assembly"``, ``"probe"`` or ``"needle"``.
    result : CalibrationResult
        Its ``parameters`` must be of the part's kind; a compliance result's covariance is
        stored as its 7 × 7 kinematic block under ``covariance`` and whole under
        ``meta["compliance"]``.

    Returns
    -------
    Calibration
        A new calibration; a meta key whose entry was set to None is removed for ``part``.

    Raises
    ------
    ConfigError
        An unknown part name (the message names it and the choices).
    TypeError
        If ``result`` does not hold the kind of errors ``part`` names (a stage result given
        for ``"assembly"`` or the reverse), which would otherwise be stored in the wrong place.
    """
    params = result.parameters
    kinds = {**dict.fromkeys(STAGE_NAMES, (StageErrors, "calibrate_stage")),
             "assembly": (AssemblyErrors, "calibrate_assembly"), "probe": (ProbeErrors, "calibrate_probe"),
             "needle": (NeedleErrors, "calibrate_needle")}
    kind, maker = kinds[check_choice("part", part, tuple(kinds))]
    if not isinstance(params, kind):
        raise TypeError(f"with_result(part={part!r}) needs a {maker} result, "
                        f"got {type(params).__name__}")
    meta = dict(base.meta)
    methods = meta.get("method")
    meta["method"] = {**methods, part: result.method} if isinstance(methods, dict) else {part: result.method}
    std = dict(meta.get("std") or {})
    if result.std is not None:
        std[part] = result.std
    else:
        std.pop(part, None)
    if std:
        meta["std"] = std
    else:
        meta.pop("std", None)
    # the uncertainty the per-target error budget propagates (trusbot.uncertainty)
    # (and a needle result's leave-one-pose-out sd, which the budget takes where it is larger)
    covariance = result.covariance
    if covariance is not None and result.compliance is not None:  # the budget's 7 x 7 block
        covariance = np.asarray(covariance, float)[:7, :7].tolist()
    for key, value in (("covariance", covariance), ("residual_sigma_mm", result.residual_sigma_mm),
                       ("residual_dof", result.residual_dof), ("tracker_sigma_mm", result.tracker_sigma_mm),
                       ("residual_components_mm", getattr(result, "residual_components_mm", None)),
                       ("pose_jackknife_std", getattr(result, "pose_jackknife_std", None))):
        entry = dict(meta.get(key) or {})
        if value is not None:
            entry[part] = value
        else:
            entry.pop(part, None)
        if entry:
            meta[key] = entry
        else:
            meta.pop(key, None)
    _compliance_meta(meta, part, result)
    if isinstance(params, AssemblyErrors):
        return dataclasses.replace(base, assembly=params, meta=meta)
    if isinstance(params, ProbeErrors):
        return dataclasses.replace(base, probe=params, meta=meta)
    if isinstance(params, NeedleErrors):
        return dataclasses.replace(base, needle=params, meta=meta)
    return dataclasses.replace(base.with_stage(part, params), meta=meta)


def _compliance_meta(meta: dict, part: str, result: CalibrationResult) -> None:
    """Keep a result's model, compliance (with its joint covariance) and lack of fit in ``meta``.

    ``meta["compliance"][stage]`` = ``{"parameters": {cf_x, cf_y, c_asym}, "std": {...},
    "names": [the 7 errors then the 3], "covariance": 10 x 10}`` (the kinematic and compliance
    parameters' joint covariance, for the tip-error budget); a kinematic stage result removes
    the stage's entry. ``meta["model"][part]`` and ``meta["lack_of_fit"][part]``
    (``pure_error_mm``, ``lack_of_fit_mm``, ``lack_of_fit_p``, ...) likewise.
    """
    def put(key: str, value) -> None:
        entry = dict(meta.get(key) or {})
        if value is None:
            entry.pop(part, None)
        else:
            entry[part] = value
        if entry:
            meta[key] = entry
        else:
            meta.pop(key, None)

    if part in ("top", "bottom"):
        comp = None
        if result.compliance is not None:
            comp = {"parameters": result.compliance.as_dict(), "names": list(CompliantStage.NAMES)}
            if result.std is not None:
                comp["std"] = {n: result.std[n] for n in StageCompliance.NAMES}
            if result.covariance is not None:
                comp["covariance"] = result.covariance
        put(COMPLIANCE_META_KEY, comp)
    put("model", result.model if part in ("top", "bottom", "assembly") else None)
    put("lack_of_fit", None if result.lack_of_fit is None else result.lack_of_fit.to_dict())


def calibration_from_results(top: CalibrationResult, bottom: CalibrationResult,
                             assembly: CalibrationResult | None = None) -> Calibration:
    """A :class:`Calibration` with the results' parameters and their method/std as meta.

    Parameters
    ----------
    top, bottom : CalibrationResult
        The stage results (:class:`~trusbot.params.StageErrors`).
    assembly : CalibrationResult, optional
        The assembly result; its part stays zero when omitted.

    Returns
    -------
    Calibration
        :func:`with_result` of each on an empty calibration (probe and needle zero).
    """
    cal = with_result(with_result(Calibration(), "top", top), "bottom", bottom)
    return cal if assembly is None else with_result(cal, "assembly", assembly)


def calibrate_two_step(top: StageData, bottom: StageData, assembly: AssemblyData,
                       method: str = "infopso", *, geometry: RobotGeometry = RobotGeometry(),
                       rng: RNGLike = 0, options: CalibrationOptions = CalibrationOptions()
                       ) -> TwoStepResult:
    """Calibrate both stages with ``method``, then the assembly with the stages fixed.

    ``rng`` (:mod:`trusbot.randomness`) gives the three steps the seeds s, s + 1 and s + 2 of
    ``s = seed_from(rng)``.

    Parameters
    ----------
    top, bottom : StageData
        Each stage's measurements (joints rad, stage ends mm, stage frame).
    assembly : AssemblyData
        The assembly's (joints rad, T2 and tip mm, base frame).
    method : {"infopso", "pso", "lm", "map"}
        For all three steps.
    geometry : RobotGeometry
        The designed geometry (``geometry.top``, ``geometry.bottom`` for the stage steps).
    rng : int, numpy.random.Generator or None
        Seeds the three steps as above.
    options : CalibrationOptions
        For all three steps (always ``model="kinematic"``).

    Returns
    -------
    TwoStepResult
        The combined calibration and the three step results.
    """
    s = seed_from(rng)
    rt = calibrate_stage(top, method, geometry=geometry.top, rng=s, options=options)
    rb = calibrate_stage(bottom, method, geometry=geometry.bottom, rng=s + 1, options=options)
    stages = calibration_from_results(rt, rb)
    ra = calibrate_assembly(assembly, stages, method, geometry=geometry, rng=s + 2, options=options)
    return TwoStepResult(calibration_from_results(rt, rb, ra), rt, rb, ra)
