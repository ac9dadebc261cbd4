"""The paper's two-step calibration (Fig. 13): both stages, then the assembly."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ..io.measurements import AssemblyData, StageData
from ..params import AssemblyErrors, Calibration, NeedleErrors, ProbeErrors, RobotGeometry, StageErrors
from ..randomness import RNGLike, seed_from
from .calibrate import CalibrationOptions, calibrate_assembly, calibrate_stage
from .result import CalibrationResult

__all__ = ["TwoStepResult", "calibrate_two_step", "calibration_from_results", "with_result"]


@dataclass
class TwoStepResult:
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

    Raises
    ------
    TypeError
        If ``result`` does not hold the kind of errors ``part`` names (a stage result given
        for ``"assembly"`` or the reverse), which would otherwise be stored in the wrong place.
    """
    params = result.parameters
    kinds = {"assembly": (AssemblyErrors, "calibrate_assembly"), "probe": (ProbeErrors, "calibrate_probe"),
             "needle": (NeedleErrors, "calibrate_needle")}
    kind, maker = kinds.get(part, (StageErrors, "calibrate_stage"))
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
    for key, value in (("covariance", result.covariance), ("residual_sigma_mm", result.residual_sigma_mm),
                       ("residual_dof", result.residual_dof), ("tracker_sigma_mm", result.tracker_sigma_mm),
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
    if isinstance(params, AssemblyErrors):
        return dataclasses.replace(base, assembly=params, meta=meta)
    if isinstance(params, ProbeErrors):
        return dataclasses.replace(base, probe=params, meta=meta)
    if isinstance(params, NeedleErrors):
        return dataclasses.replace(base, needle=params, meta=meta)
    return dataclasses.replace(base.with_stage(part, params), meta=meta)


def calibration_from_results(top: CalibrationResult, bottom: CalibrationResult,
                             assembly: CalibrationResult | None = None) -> Calibration:
    """A :class:`Calibration` with the results' parameters and their method/std as meta."""
    cal = with_result(with_result(Calibration(), "top", top), "bottom", bottom)
    return cal if assembly is None else with_result(cal, "assembly", assembly)


def calibrate_two_step(top: StageData, bottom: StageData, assembly: AssemblyData,
                       method: str = "infopso", *, geometry: RobotGeometry = RobotGeometry(),
                       rng: RNGLike = 0, options: CalibrationOptions = CalibrationOptions()
                       ) -> TwoStepResult:
    """Calibrate both stages with ``method``, then the assembly with the stages fixed.

    ``rng`` (:mod:`trusbot.randomness`) gives the three steps the seeds s, s + 1 and s + 2 of
    ``s = seed_from(rng)``.
    """
    s = seed_from(rng)
    rt = calibrate_stage(top, method, geometry=geometry.top, rng=s, options=options)
    rb = calibrate_stage(bottom, method, geometry=geometry.bottom, rng=s + 1, options=options)
    stages = calibration_from_results(rt, rb)
    ra = calibrate_assembly(assembly, stages, method, geometry=geometry, rng=s + 2, options=options)
    return TwoStepResult(calibration_from_results(rt, rb, ra), rt, rb, ra)
