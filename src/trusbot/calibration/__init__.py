"""Calibration: informative values, PSO and InfoPSO (the paper's), LM and MAP, verification."""

from .calibrate import (METHODS, CalibrationOptions, assembly_bounds, calibrate_assembly,
                        calibrate_stage, stage_bounds)
from .fitness import AssemblyFitness, StageFitness, average_error_mm
from .identifiability import Observability, covariance_report, observability
from .infopso import InfoPSOOptions, InfoPSOResult, infopso
from .informative import (PAPER_TABLE1, InformativeValues, collinearity_index, groups_by_magnitude,
                          informative_values)
from .priors import PHYSICAL_LENGTH_LIMIT_MM, ManufacturingTolerances
from .pso import PSOOptions, PSOResult, pso
from .result import CalibrationResult
from .two_step import TwoStepResult, calibrate_two_step, calibration_from_results, with_result
from .verify import PAPER_VERIFICATION, VerificationResult, verify

__all__ = [
    "METHODS", "CalibrationOptions", "calibrate_stage", "calibrate_assembly", "stage_bounds",
    "assembly_bounds", "StageFitness", "AssemblyFitness", "average_error_mm", "Observability",
    "observability", "covariance_report", "InfoPSOOptions", "InfoPSOResult", "infopso",
    "InformativeValues", "informative_values", "groups_by_magnitude", "collinearity_index",
    "PAPER_TABLE1", "ManufacturingTolerances", "PHYSICAL_LENGTH_LIMIT_MM", "PSOOptions", "PSOResult",
    "pso", "CalibrationResult", "TwoStepResult", "calibrate_two_step", "calibration_from_results",
    "with_result",
    "verify", "VerificationResult", "PAPER_VERIFICATION",
]
