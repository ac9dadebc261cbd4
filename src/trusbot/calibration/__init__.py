"""Calibration: informative values, PSO and InfoPSO (the paper's), LM and MAP, verification;
the serial parts (probe manipulator, needle driver: :mod:`.serial`).

Names are imported on first use (``trusbot.calibration.calibrate_stage`` loads the solvers,
``trusbot.calibration.METHODS`` does not).
"""

from typing import TYPE_CHECKING

from .._lazy import lazy_names

if TYPE_CHECKING:
    from ..tolerances import PHYSICAL_LENGTH_LIMIT_MM, ManufacturingTolerances
    from .calibrate import (CalibrationOptions, assembly_bounds, calibrate_assembly, calibrate_stage,
                            stage_bounds)
    from .design import PoseDesign, PoseEvaluation, candidate_joints, design_criterion, design_poses, evaluate_poses
    from .fitness import AssemblyFitness, StageFitness, average_error_mm
    from .identifiability import (CovarianceReport, Observability, covariance_report,
                                  observability)
    from .infopso import InfoPSOOptions, InfoPSOResult, infopso
    from .informative import (PAPER_TABLE1, InformativeValues, collinearity_index, groups_by_magnitude,
                              informative_values)
    from .least_squares import LSFit, fit_lm, fit_map
    from .pso import PSOOptions, PSOResult, pso
    from .registration import Registration, RegistrationError, register, rigid_fit
    from .result import METHODS, CalibrationResult
    from .serial import SerialCalibrationResult, calibrate_needle, calibrate_probe
    from .serial_identifiability import Identifiability, needle_identifiability, probe_identifiability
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
    "PoseDesign", "PoseEvaluation", "CovarianceReport", "candidate_joints", "design_criterion",
    "design_poses", "evaluate_poses",
    "LSFit", "fit_lm", "fit_map",
    "Registration", "RegistrationError", "register", "rigid_fit",
    "Identifiability", "SerialCalibrationResult", "calibrate_probe", "calibrate_needle",
    "probe_identifiability", "needle_identifiability",
]

__getattr__, __dir__ = lazy_names(__name__, {
    **dict.fromkeys(("CalibrationOptions", "calibrate_stage", "calibrate_assembly", "stage_bounds",
                     "assembly_bounds"), ".calibrate"),
    **dict.fromkeys(("PoseDesign", "PoseEvaluation", "candidate_joints", "design_criterion", "design_poses",
                     "evaluate_poses"), ".design"),
    **dict.fromkeys(("LSFit", "fit_lm", "fit_map"), ".least_squares"),
    **dict.fromkeys(("StageFitness", "AssemblyFitness", "average_error_mm"), ".fitness"),
    **dict.fromkeys(("Observability", "observability", "covariance_report", "CovarianceReport"),
                    ".identifiability"),
    **dict.fromkeys(("InfoPSOOptions", "InfoPSOResult", "infopso"), ".infopso"),
    **dict.fromkeys(("InformativeValues", "informative_values", "groups_by_magnitude",
                     "collinearity_index", "PAPER_TABLE1"), ".informative"),
    **dict.fromkeys(("ManufacturingTolerances", "PHYSICAL_LENGTH_LIMIT_MM"), "..tolerances"),
    **dict.fromkeys(("PSOOptions", "PSOResult", "pso"), ".pso"),
    **dict.fromkeys(("METHODS", "CalibrationResult"), ".result"),
    **dict.fromkeys(("SerialCalibrationResult", "calibrate_probe", "calibrate_needle"), ".serial"),
    **dict.fromkeys(("Identifiability", "probe_identifiability", "needle_identifiability"),
                    ".serial_identifiability"),
    **dict.fromkeys(("Registration", "RegistrationError", "register", "rigid_fit"), ".registration"),
    **dict.fromkeys(("TwoStepResult", "calibrate_two_step", "calibration_from_results", "with_result"),
                    ".two_step"),
    **dict.fromkeys(("VerificationResult", "PAPER_VERIFICATION", "verify"), ".verify"),
})
