"""The result of a calibration, whatever the method, and the methods by name.

A light module (no solver is imported): the CLI's choices come from :data:`METHODS` and
:data:`SERIAL_METHODS`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from ..errors import check_choice
from ..params import AssemblyErrors, NeedleErrors, ProbeErrors, StageErrors
from .identifiability import Observability
from ..tolerances import PHYSICAL_LENGTH_LIMIT_MM
from .solver_result import SolverResult

if TYPE_CHECKING:
    from ..kinematics.compliance import StageCompliance
    from .compliance import CrossValidation, LackOfFit

__all__ = ["CalibrationResult", "METHODS", "SERIAL_METHODS", "check_method"]

#: The paper's InfoPSO and traditional PSO, Levenberg–Marquardt, and MAP with the
#: manufacturing-tolerance prior: the stage and assembly calibrations' ``method``.
METHODS: tuple[str, ...] = ("infopso", "pso", "lm", "map")

#: The methods of the serial parts (probe manipulator, needle driver): least squares of the
#: identifiable parameters, and MAP with the tolerance priors (:mod:`.serial`).
SERIAL_METHODS: tuple[str, ...] = ("lm", "map")


def check_method(method: str, *, serial: bool = False) -> str:
    """``method`` if it names a calibration method; the one check of every ``calibrate_*``.

    Parameters
    ----------
    method : str
        The method asked for.
    serial : bool
        Check against :data:`SERIAL_METHODS` (probe manipulator, needle driver) instead of
        :data:`METHODS` (stages, assembly).

    Returns
    -------
    str
        ``method``, unchanged.

    Raises
    ------
    ConfigError
        An unknown method; the message names it and the choices.
    """
    if serial:
        return check_choice("method for a serial part", method, SERIAL_METHODS)
    return check_choice("method", method, METHODS)


@dataclass(frozen=True)
class CalibrationResult(SolverResult):
    """Identified parameters and how much to trust them.

    The :class:`SolverResult` fields are those of the method's solver: ``x`` the parameters as
    a vector (in :attr:`StageErrors.NAMES` or :attr:`AssemblyErrors.NAMES` order), ``fun`` the
    fitness there (mm²), ``nit`` the solver's iterations.

    Attributes
    ----------
    method : str
        ``infopso``, ``pso``, ``lm`` or ``map``.
    parameters : StageErrors, AssemblyErrors, ProbeErrors or NeedleErrors
        The identified errors (rad, mm, 1 as the part's ``UNITS``).
    initial_error_mm, average_error_mm : float
        sqrt of the fitness (eq. 7 or 8) at zero errors and at the result.
    seconds : float
        Solver time (data loading and reporting excluded).
    nfev : int
        Fitness evaluations (one per particle per swarm call; one per residual call for LS).
    std : dict or None
        Per-parameter standard deviations (LS methods), same units as the parameters.
    correlation : list of list or None
        Correlation matrix of the parameters, (p, p) (LS methods).
    covariance : list of list or None
        Covariance of the parameters (posterior for MAP), (p, p) in their units (LS methods).
    observability : Observability or None
        Of the tolerance-scaled Jacobian at the result, for the poses used.
    residual_sigma_mm : float or None
        Residual scale per axis the data show (σ̂), mm.
    residual_dof : float or None
        Degrees of freedom ν of σ̂ (residuals less the effective number of parameters).
    tracker_sigma_mm : float or None
        The tracker's σ per axis the fit assumed (the floor of σ̂), mm: the tip-error budget
        tests σ̂ against it (χ², ν) and does not count it again as the robot's scatter.
    residual_components_mm : list of float or None
        Each residual component's own σ̂ (x, y of a stage; tip x, y, z and T2 x, y, z of the
        assembly), mm: the budget puts a misfit along the axes it lies on.
    history : list of float
        Best fitness per iteration (PSO) or per sweep (InfoPSO).
    warnings : list of str
        What the user should know (unphysical lengths, weak combinations, lack of fit).
    success : bool
        Whether the solver stopped on its convergence test (False: at its iteration
        or sweep cap, so the result is where it stopped rather than an optimum).
    model : str
        ``kinematic`` (eq. 3 or 8) or ``compliance`` (a stage: eq. 3 plus the load's deflection,
        :mod:`trusbot.kinematics.compliance`; the assembly: offsets fitted on the stages'
        deflected model).
    compliance : StageCompliance or None
        A stage's identified compliance (``x`` then holds its three values after the seven errors).
    lack_of_fit : LackOfFit or None
        Pure error and lack of fit from repeated poses (None without replicates).
    cross_validation : CrossValidation or None
        ``--model auto``: the grouped K-fold comparison and the choice.
    model_reason : str
        Why this model, in words.
    """

    method: str
    parameters: StageErrors | AssemblyErrors | ProbeErrors | NeedleErrors
    initial_error_mm: float
    average_error_mm: float
    seconds: float
    std: dict | None = None
    correlation: list | None = None
    covariance: list | None = None
    observability: Observability | None = None
    residual_sigma_mm: float | None = None
    residual_dof: float | None = None
    tracker_sigma_mm: float | None = None
    residual_components_mm: list | None = None
    history: list = field(default_factory=list)
    warnings: list = field(default_factory=list)
    model: str = "kinematic"
    compliance: StageCompliance | None = None
    lack_of_fit: LackOfFit | None = None
    cross_validation: CrossValidation | None = None
    model_reason: str = ""

    @property
    def pure_error_mm(self) -> list[float] | None:
        """Repeatability σ per residual component from the replicates, mm (None without).

        Returns
        -------
        list of float or None
            ``lack_of_fit.pure_error_mm`` (x, y of a stage; tip x, y, z and T2 x, y, z of the
            assembly), mm.
        """
        return None if self.lack_of_fit is None else list(self.lack_of_fit.pure_error_mm)

    @property
    def lack_of_fit_mm(self) -> float | None:
        """Systematic error left by the fit, rms per residual component, mm (None without replicates;
        per component in ``lack_of_fit.lack_of_fit_mm``).

        Returns
        -------
        float or None
            :attr:`LackOfFit.lack_of_fit_axis_mm`, mm.
        """
        return None if self.lack_of_fit is None else self.lack_of_fit.lack_of_fit_axis_mm

    @property
    def lack_of_fit_p(self) -> float | None:
        """p-value of the lack-of-fit F-test (None without replicates).

        Returns
        -------
        float or None
            In [0, 1].
        """
        return None if self.lack_of_fit is None else self.lack_of_fit.lack_of_fit_p

    @property
    def physical(self) -> bool:
        """True when no stage length error exceeds the physical limit (5 mm).

        Returns
        -------
        bool
            max(|δr|, |δd1|, |δd2|) ≤ ``PHYSICAL_LENGTH_LIMIT_MM`` for stage parameters; always
            True for the other parts.
        """
        if isinstance(self.parameters, StageErrors):
            return self.parameters.max_length_error_mm() <= PHYSICAL_LENGTH_LIMIT_MM
        return True

    def to_dict(self) -> dict:
        """JSON form (what ``calibrate --json`` prints).

        Returns
        -------
        dict
            ``method``, ``parameters`` (name: value, rad and mm), both errors (mm), ``seconds``,
            ``nfev``, ``nit``, ``success``, ``physical``, ``warnings``, ``message``, ``history``,
            ``model``, the three lack-of-fit numbers (None without replicates); ``std`` with
            ``correlation``, ``covariance``, σ̂ and ν, observability, compliance, cross-validation
            and lack of fit when present. ``x`` and ``fun`` are not written.
        """
        out = {
            "method": self.method,
            "parameters": self.parameters.as_dict(),
            "initial_error_mm": self.initial_error_mm,
            "average_error_mm": self.average_error_mm,
            "seconds": self.seconds,
            "nfev": self.nfev,
            "nit": self.nit,
            "success": self.success,
            "physical": self.physical,
            "warnings": self.warnings,
            "message": self.message,
        }
        if self.std is not None:
            out["std"] = self.std
            out["correlation"] = self.correlation
        if self.covariance is not None:
            out["covariance"] = self.covariance
        for key in ("residual_sigma_mm", "residual_dof", "tracker_sigma_mm"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        if self.observability is not None:
            out["observability"] = self.observability.to_dict()
        out["history"] = [float(h) for h in np.asarray(self.history, float)]
        out["model"] = self.model
        if self.model_reason:
            out["model_reason"] = self.model_reason
        if self.compliance is not None:
            comp = self.compliance.as_dict()
            from .compliance import NOT_IDENTIFIABLE
            part: dict = {"parameters": comp,
                          "load_direction_deg": self.compliance.load_direction_deg,
                          "not_identifiable": NOT_IDENTIFIABLE}
            if self.std is not None:
                part["std"] = {n: self.std[n] for n in comp if n in self.std}
            out["compliance"] = part
        if self.cross_validation is not None:
            out["cross_validation"] = self.cross_validation.to_dict()
        out["pure_error_mm"] = self.pure_error_mm
        out["lack_of_fit_mm"] = self.lack_of_fit_mm
        out["lack_of_fit_p"] = self.lack_of_fit_p
        if self.lack_of_fit is not None:
            out["lack_of_fit"] = self.lack_of_fit.to_dict()
        return out
