"""The per-target tip-error budget (:mod:`.budget`) and what it knows (:mod:`.sources`)."""

from .budget import (BudgetedPlan, ImageTarget, TipErrorBudget, TipJacobians, ellipsoid, largest_uncalibrated_term,
                     mahalanobis2, plan_with_budget, robot_tip_covariance, tip_error_budget, tip_jacobians)
from .sources import (ALL_PARTS, DEFAULT_TRACKER_SIGMA_MM, MISFIT_ALPHA, PARTS, SERIAL_PARTS, Assumption,
                      CalibrationUncertainty, ErrorSources, ModelError, Origin, PartUncertainty, Source, Topic,
                      sources_from_calibration, workable_stage_prior)

__all__ = ["TipJacobians", "tip_jacobians", "ErrorSources", "sources_from_calibration", "TipErrorBudget",
           "tip_error_budget", "robot_tip_covariance", "ellipsoid", "mahalanobis2", "ImageTarget",
           "BudgetedPlan", "plan_with_budget", "largest_uncalibrated_term", "PARTS", "SERIAL_PARTS", "ALL_PARTS",
           "Source", "Topic", "Origin", "Assumption", "ModelError", "PartUncertainty", "CalibrationUncertainty",
           "DEFAULT_TRACKER_SIGMA_MM", "MISFIT_ALPHA", "workable_stage_prior"]
