"""The paper's two-step calibration (Fig. 13): both stages, then the assembly."""

from __future__ import annotations

from dataclasses import dataclass

from ..io.measurements import AssemblyData, StageData
from ..params import Calibration, RobotGeometry
from .calibrate import CalibrationOptions, calibrate_assembly, calibrate_stage
from .result import CalibrationResult

__all__ = ["TwoStepResult", "calibrate_two_step", "calibration_from_results"]


@dataclass
class TwoStepResult:
    calibration: Calibration
    top: CalibrationResult
    bottom: CalibrationResult
    assembly: CalibrationResult


def calibration_from_results(top: CalibrationResult, bottom: CalibrationResult,
                             assembly: CalibrationResult | None = None) -> Calibration:
    """A :class:`Calibration` with the results' parameters and their method/std as meta."""
    meta = {"method": {"top": top.method, "bottom": bottom.method}}
    std = {k: r.std for k, r in (("top", top), ("bottom", bottom)) if r.std is not None}
    if assembly is not None:
        meta["method"]["assembly"] = assembly.method
        if assembly.std is not None:
            std["assembly"] = assembly.std
    if std:
        meta["std"] = std
    cal = Calibration(top=top.parameters, bottom=bottom.parameters, meta=meta)
    if assembly is not None:
        cal = Calibration(top=top.parameters, bottom=bottom.parameters,
                          assembly=assembly.parameters, meta=meta)
    return cal


def calibrate_two_step(top: StageData, bottom: StageData, assembly: AssemblyData,
                       method: str = "infopso", *, geometry: RobotGeometry = RobotGeometry(),
                       seed: int = 0, options: CalibrationOptions = CalibrationOptions()
                       ) -> TwoStepResult:
    """Calibrate both stages with ``method``, then the assembly with the stages fixed."""
    rt = calibrate_stage(top, method, geometry=geometry.top, seed=seed, options=options)
    rb = calibrate_stage(bottom, method, geometry=geometry.bottom, seed=seed + 1, options=options)
    stages = calibration_from_results(rt, rb)
    ra = calibrate_assembly(assembly, stages, method, geometry=geometry, seed=seed + 2, options=options)
    return TwoStepResult(calibration_from_results(rt, rb, ra), rt, rb, ra)
