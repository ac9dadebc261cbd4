"""What the tip-error budget knows: a calibration's uncertainty, typed, and the sources it implies.

A calibration file carries its uncertainty in ``Calibration.meta`` (JSON): per part
``covariance`` (the MAP posterior), ``std``, ``residual_sigma_mm`` (σ̂, the fit's residual
scale per axis), ``residual_dof`` (its degrees of freedom ν), ``tracker_sigma_mm`` (the
tracker's noise σ_t the fit assumed), ``pose_jackknife_std`` (the needle driver's
leave-one-pose-out sd) and, from fits of replicated poses, ``lack_of_fit``
(``pure_error_mm``, ``lack_of_fit_mm``, ``lack_of_fit_p``). :meth:`CalibrationUncertainty.
from_calibration` is the one place that reads them; everything downstream takes arrays.

The robot's non-parametric error at a stage end, and what the model misses
---------------------------------------------------------------------------
A fit's σ̂² holds the tracker's noise σ_t², the robot's pose scatter and whatever the model
does not describe. The tracker's noise is in the calibration data, not in the robot's
motion: it reaches the tip through the parameters' covariance and must not be counted again,
so only the excess σ_x² = max(σ̂² − σ_t², 0) is the robot's. Whether there is an excess at
all is a test: under "the fit leaves only the tracker's noise", ν σ̂²/σ_t² ~ χ²_ν (not a
fixed ratio: with ν = 400 a σ̂ 10 % above σ_t is already significant, with ν = 10 twice is
not). Then

- with replicated poses (``lack_of_fit``): the pure error's excess over σ_t is the pose
  scatter (:attr:`Source.POSE_SCATTER`), the lack of fit the model error
  (:attr:`Source.MODEL_ERROR`);
- without replicates, when the χ² test rejects at :data:`MISFIT_ALPHA`, the excess enters
  as model error (repeatability and a systematic misfit cannot be told apart; the budget
  takes it as random, per axis, at that stage end) and an assumption and a warning say so;
  when the test does not reject, there is nothing beyond the tracker to add;
- the assembly's fit sees the stages' scatter as well (through the lever of the needle,
  |∂tip/∂T| ≤ 1 + l/|T2 − T1| ≈ 1.6 at the deepest target), so only its excess over
  σ_t² + that lever² × the stages' larger excess is an effect of the assembled robot that
  neither stage shows (a sag of the whole, a bending needle guide): model error at the tip,
  per axis where the fit's tip residual components are stored (``residual_components_mm``:
  a sag along −y is put along y, not spread over x and z where the tip is exact), else
  isotropic.

A stage calibrated with the load's compliance carries the joint covariance of its seven
errors and three compliance parameters (``meta["compliance"][stage]["covariance"]``, 10 × 10);
the budget takes it whole (without it, the compliance's prior, said in ``assumptions``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Mapping

import numpy as np
from scipy import stats
from scipy.linalg import block_diag

from ..calibration.registration import Registration
from ..errors import ConfigError
from ..kinematics.compliance import COMPLIANCE_META_KEY, StageCompliance, compliance_of
from ..params import AssemblyErrors, Calibration, NeedleErrors, ProbeErrors, StageErrors, StageGeometry
from ..tolerances import ManufacturingTolerances

__all__ = ["Source", "Topic", "Origin", "Assumption", "ModelError", "PartUncertainty",
           "CalibrationUncertainty", "ErrorSources", "sources_from_calibration", "PARTS",
           "SERIAL_PARTS", "ALL_PARTS", "COMPLIANT_NAMES", "DEFAULT_TRACKER_SIGMA_MM", "MISFIT_ALPHA", "ASSEMBLY_LEVER",
           "workable_stage_prior"]

#: Positioner calibration parts with a parameter covariance, and their parameter names.
PARTS: dict[str, tuple[str, ...]] = {"top": StageErrors.NAMES, "bottom": StageErrors.NAMES,
                                     "assembly": AssemblyErrors.NAMES}

#: A stage with the load's compliance: its seven errors, then (cf_x, cf_y, c_asym).
COMPLIANT_NAMES: tuple[str, ...] = StageErrors.NAMES + StageCompliance.NAMES

#: The serial parts (needle driver, probe manipulator) and their parameter names.
SERIAL_PARTS: dict[str, tuple[str, ...]] = {"needle": NeedleErrors.NAMES, "probe": ProbeErrors.NAMES}

#: Every part a calibration file's ``meta["covariance"]`` may hold.
ALL_PARTS: dict[str, tuple[str, ...]] = {**PARTS, **SERIAL_PARTS}

#: The tracker σ per axis (mm) a calibration file that does not state one was fitted with
#: (``CalibrationOptions.tracker_sigma_mm``'s default).
DEFAULT_TRACKER_SIGMA_MM = 0.015

#: Level of the χ² misfit test of a fit's σ̂ against the tracker's σ.
MISFIT_ALPHA = 0.01

#: Largest gain of a stage end's error at the needle tip over the planning workspace
#: (1 + l/|T2 − T1|, l ≤ 60 mm of needle beyond T2, 105 mm between the stage planes).
ASSEMBLY_LEVER = 1.6


class Source(StrEnum):
    """A term of the budget (the keys of ``TipErrorBudget.contributions``)."""

    CALIBRATION = "calibration"
    NEEDLE_DRIVER = "needle_driver"
    PROBE_MANIPULATOR = "probe_manipulator"
    ENCODERS = "encoders"
    POSE_SCATTER = "pose_scatter"
    MODEL_ERROR = "model_error"
    REGISTRATION = "registration"


class Topic(StrEnum):
    """What an assumption is about: a calibration part, or a source of the budget."""

    TOP = "top"
    BOTTOM = "bottom"
    ASSEMBLY = "assembly"
    NEEDLE = "needle"
    PROBE = "probe"
    ENCODERS = "encoders"
    REGISTRATION = "registration"
    IMAGE_TARGET = "image_target"


class Origin(StrEnum):
    """Where a part's parameter covariance came from."""

    COVARIANCE = "covariance"
    STD = "std"
    TOLERANCES = "tolerances"
    GIVEN = "given"


class Assumption(str):
    """A sentence the budget prints, tagged with what it is about (:class:`Topic`).

    A ``str`` (it prints, compares and serialises as its text); filters use ``topic``, never
    the text.

    >>> a = Assumption("probe: not calibrated", Topic.PROBE)
    >>> (a.topic is Topic.PROBE, a == "probe: not calibrated")
    (True, True)
    """

    topic: Topic

    def __new__(cls, text: str, topic: Topic) -> Assumption:
        obj = super().__new__(cls, text)
        obj.topic = Topic(topic)
        return obj


@dataclass(frozen=True)
class ModelError:
    """A fit's misfit beyond the tracker's noise, per axis.

    Attributes
    ----------
    part : str
        ``top``, ``bottom`` or ``assembly``.
    sigma_mm : float
        The model-error σ per axis the budget adds, mm (0 when the test does not reject).
    pose_sigma_mm : float
        The pose scatter σ per axis (the replicates' pure error beyond the tracker), mm;
        0 without replicates.
    p_value : float
        Of the misfit test: the replicates' F-test of lack of fit, or without replicates
        the χ² test of ν σ̂²/σ_t² (its upper tail).
    basis : str
        ``"replicates"`` or ``"chi2"``.
    residual_sigma_mm, tracker_sigma_mm, dof : float
        σ̂, σ_t and ν of the test, mm, mm, 1.
    significant : bool
        ``p_value < MISFIT_ALPHA``: the fit leaves more than the tracker's noise.
    axes_mm : tuple of 3 float, optional
        The assembly's model error per axis of the tip (x, y, z), mm: from its fit's tip
        residual components, each one's excess over the null; a misfit lies along the axes it
        shows in (a sag along −y), and one σ for all would spread it over x and z, where the
        tip is exact, and leave too little along y. ``sigma_mm`` is then their rms.
    """

    part: str
    sigma_mm: float
    pose_sigma_mm: float
    p_value: float
    basis: str
    residual_sigma_mm: float
    tracker_sigma_mm: float
    dof: float
    axes_mm: tuple[float, float, float] | None = None

    @property
    def significant(self) -> bool:
        return self.p_value < MISFIT_ALPHA

    def warning(self) -> str | None:
        """The misfit in words, or None when the fit leaves only the tracker's noise.

        Returns
        -------
        str or None
            One sentence naming the part, σ̂ against σ_t (or the lack of fit against the
            repeatability), the test's p and the σ per axis the budget adds; None when not
            :attr:`significant`.
        """
        if not self.significant:
            return None
        where = "the assembled robot" if self.part == "assembly" else f"the {self.part} stage"
        ratio = self.residual_sigma_mm / self.tracker_sigma_mm
        p = f"p = {self.p_value:.2g}" if self.p_value >= 1e-12 else "p < 1e-12"
        if self.basis == "replicates":
            return (f"{self.part}: the calibration's model leaves a systematic error of "
                    f"{self.sigma_mm:.3g} mm per axis beyond the repeatability of {self.pose_sigma_mm:.3g} mm "
                    f"(lack-of-fit {p}): the tip-error budget adds it as model error")
        along = ("" if self.axes_mm is None else
                 " (x, y, z at the tip: " + ", ".join(f"{v:.3g}" for v in self.axes_mm) + " mm)")
        return (f"{self.part}: the calibration leaves σ̂ = {self.residual_sigma_mm:.3g} mm per axis, "
                f"{ratio:.3g} × the tracker's {self.tracker_sigma_mm:.3g} mm (χ² test, ν = {self.dof:.0f}, "
                f"{p}): {where} moves in a way its model does not describe "
                "(repeatability or an unmodelled effect; without repeated poses the data cannot tell "
                f"which). The tip-error budget adds {self.sigma_mm:.3g} mm per axis as model error{along}")

    @classmethod
    def test(cls, part: str, residual_sigma_mm: float, dof: float, tracker_sigma_mm: float,
             explained_mm: float = 0.0, lack_of_fit: Mapping[str, Any] | None = None,
             tip_components_mm: np.ndarray | None = None) -> ModelError:
        """The misfit of one fit (module notes).

        Parameters
        ----------
        part : str
            The fit's part (``top``, ``bottom``, ``assembly``), carried into the result.
        residual_sigma_mm, dof : float
            The fit's σ̂ (mm) and its degrees of freedom ν.
        tracker_sigma_mm : float
            The tracker's σ per axis, mm.
        explained_mm : float
            Scatter per axis the fit's residuals carry from elsewhere (the stages' at the
            assembly's points), mm: taken out with the tracker's.
        lack_of_fit : mapping, optional
            ``pure_error_mm`` (scalar or per axis), ``lack_of_fit_mm``, ``lack_of_fit_p``
            from replicated poses.
        tip_components_mm : array_like, shape (3,), optional
            The assembly fit's σ̂ of the tip's x, y, z residuals, mm: the model error is then
            given per axis (``axes_mm``) when the test rejects.

        Returns
        -------
        ModelError
            With replicates: ``sigma_mm`` the lack of fit (mm) when its p < :data:`MISFIT_ALPHA`,
            else 0, and ``pose_sigma_mm`` = sqrt(max(pure² − σ_t² − explained², 0)) (pure the
            RMS of the per-axis pure errors); basis ``"replicates"``. Without: p the χ²_ν upper
            tail of ν σ̂²/(σ_t² + explained²) (0 when that denominator is 0), ``sigma_mm`` the
            excess sqrt(max(σ̂² − σ_t² − explained², 0)) when p < :data:`MISFIT_ALPHA`, else
            0, ``pose_sigma_mm`` 0; basis ``"chi2"``.
            Without replicates and with ``tip_components_mm``: ``axes_mm`` the excess per tip axis
            when p < :data:`MISFIT_ALPHA` (``sigma_mm`` their rms).
        """
        null2 = tracker_sigma_mm**2 + explained_mm**2
        if lack_of_fit is not None:
            pure = float(np.sqrt(np.mean(np.square(np.asarray(lack_of_fit["pure_error_mm"], float)))))
            p = float(lack_of_fit["lack_of_fit_p"])
            lof = float(lack_of_fit["lack_of_fit_mm"])
            model = lof if p < MISFIT_ALPHA else 0.0
            return cls(part, model, math.sqrt(max(pure**2 - null2, 0.0)), p, "replicates",
                       residual_sigma_mm, tracker_sigma_mm, dof)
        p = float(stats.chi2.sf(dof * residual_sigma_mm**2 / null2, dof)) if null2 > 0 else 0.0
        excess = math.sqrt(max(residual_sigma_mm**2 - null2, 0.0))
        axes: tuple[float, float, float] | None = None
        if tip_components_mm is not None and p < MISFIT_ALPHA:
            c = np.asarray(tip_components_mm, float).reshape(3)
            ax, ay, az = (float(v) for v in np.sqrt(np.maximum(c**2 - null2, 0.0)))
            axes = (ax, ay, az)
            excess = float(np.sqrt(np.mean(np.square(axes))))
        return cls(part, excess if p < MISFIT_ALPHA else 0.0, 0.0, p, "chi2", residual_sigma_mm,
                   tracker_sigma_mm, dof, axes)


@dataclass(frozen=True)
class PartUncertainty:
    """One part's parameter uncertainty as the calibration file states it.

    Attributes
    ----------
    covariance : ndarray, shape (p, p)
        In the part's ``NAMES`` order and units (rad, mm, 1).
    origin : Origin
        ``COVARIANCE`` or ``STD`` (taken as uncorrelated).
    jackknife_sd : ndarray, shape (p,) or None
        The leave-one-pose-out sd (needle driver), same units.
    """

    covariance: np.ndarray
    origin: Origin
    jackknife_sd: np.ndarray | None = None


@dataclass(frozen=True)
class CalibrationUncertainty:
    """A calibration's uncertainty, typed: the one reader of ``Calibration.meta``'s uncertainty keys.

    Attributes
    ----------
    parts : dict of str to PartUncertainty
        The parts whose file states a covariance or standard deviations.
    residual_sigma_mm : dict of str to float
        σ̂ per axis of each fit that reports one, mm.
    residual_dof : dict of str to float
        ν of each σ̂ (absent: unknown, e.g. an older file).
    tracker_sigma_mm : dict of str to float
        The tracker's σ each fit assumed, mm (absent: :data:`DEFAULT_TRACKER_SIGMA_MM`).
    lack_of_fit : dict of str to dict
        From replicated poses: ``pure_error_mm``, ``lack_of_fit_mm``, ``lack_of_fit_p``.
    compliance_covariance : dict of str to ndarray, shape (10, 10)
        Per stage with the load's compliance (``meta["compliance"][stage]["covariance"]``): the
        joint covariance of its seven errors and (cf_x, cf_y, c_asym), ``COMPLIANT_NAMES`` order
        (rad, mm, rad/mm, 1).
    residual_components_mm : dict of str to ndarray
        Each fit's σ̂ per residual component (the assembly: tip x, y, z, T2 x, y, z), mm.
    """

    parts: dict[str, PartUncertainty] = field(default_factory=dict)
    residual_sigma_mm: dict[str, float] = field(default_factory=dict)
    residual_dof: dict[str, float] = field(default_factory=dict)
    tracker_sigma_mm: dict[str, float] = field(default_factory=dict)
    lack_of_fit: dict[str, dict] = field(default_factory=dict)
    compliance_covariance: dict[str, np.ndarray] = field(default_factory=dict)
    residual_components_mm: dict[str, np.ndarray] = field(default_factory=dict)

    @classmethod
    def from_calibration(cls, calibration: Calibration) -> CalibrationUncertainty:
        """Read and check the uncertainty keys of ``calibration.meta``.

        Parameters
        ----------
        calibration : Calibration
            Its ``meta`` (from a calibration file) is read; not modified.

        Returns
        -------
        CalibrationUncertainty
            Per part of :data:`ALL_PARTS`: the covariance if stored, else the std (when every
            parameter has one) as a diagonal covariance, with the leave-one-pose-out sd when
            every parameter has one. Numbers that are not numbers (or booleans) are skipped,
            as are lack-of-fit entries missing a key.

        Raises
        ------
        ConfigError
            A covariance of the wrong shape, not symmetric or not positive semi-definite; a
            σ̂, ν or σ_t that is not a finite number ≥ 0 (ν > 0).
        """
        meta = calibration.meta or {}

        def section(key: str) -> dict:
            value = meta.get(key)
            return value if isinstance(value, dict) else {}
        cov_meta, std_meta, jk_meta = section("covariance"), section("std"), section("pose_jackknife_std")
        parts: dict[str, PartUncertainty] = {}
        for part, names in ALL_PARTS.items():
            jk = jk_meta.get(part)
            jk_sd = (_sds(jk, names, f"calibration pose_jackknife_std.{part}")
                     if isinstance(jk, dict) and all(n in jk for n in names) else None)
            if part in cov_meta:
                parts[part] = PartUncertainty(_covariance(cov_meta[part], names, f"calibration covariance.{part}"),
                                              Origin.COVARIANCE, jk_sd)
            elif isinstance(std_meta.get(part), dict) and all(n in std_meta[part] for n in names):
                sd = _sds(std_meta[part], names, f"calibration std.{part}")
                parts[part] = PartUncertainty(_covariance(np.diag(sd**2), names, f"calibration std.{part}"),
                                              Origin.STD, jk_sd)
        numbers: dict[str, dict[str, float]] = {}
        for key in ("residual_sigma_mm", "residual_dof", "tracker_sigma_mm"):
            numbers[key] = {}
            for part, value in section(key).items():
                if not isinstance(value, (int, float)) or isinstance(value, bool):
                    continue
                v = float(value)
                if not (math.isfinite(v) and v >= 0) or (key == "residual_dof" and v <= 0):
                    raise ConfigError(f"calibration {key}.{part} = {value} must be a finite number "
                                      f"{'> 0' if key == 'residual_dof' else '>= 0'}")
                numbers[key][part] = v
        lof = {part: dict(v) for part, v in section("lack_of_fit").items()
               if isinstance(v, dict) and all(k in v for k in ("pure_error_mm", "lack_of_fit_mm", "lack_of_fit_p"))}
        compliant = {}
        for stage, entry in section(COMPLIANCE_META_KEY).items():
            if stage in ("top", "bottom") and isinstance(entry, dict) and entry.get("covariance") is not None:
                names = tuple(entry.get("names") or COMPLIANT_NAMES)
                if names != COMPLIANT_NAMES:
                    raise ConfigError(f"calibration compliance.{stage}.names must be {', '.join(COMPLIANT_NAMES)}, "
                                      f"got {', '.join(map(str, names))}")
                compliant[stage] = _covariance(entry["covariance"], COMPLIANT_NAMES,
                                               f"calibration compliance.{stage}.covariance")
        components = {}
        for part, value in section("residual_components_mm").items():
            c = np.asarray(value, float) if isinstance(value, list) else np.array([np.nan])
            if c.ndim != 1 or not np.all(np.isfinite(c) & (c >= 0)):
                raise ConfigError(f"calibration residual_components_mm.{part} must be a list of "
                                  "finite numbers >= 0 (mm)")
            components[part] = c
        return cls(parts, numbers["residual_sigma_mm"], numbers["residual_dof"], numbers["tracker_sigma_mm"], lof,
                   compliant, components)

    def misfit(self, part: str, explained_mm: float = 0.0) -> ModelError | None:
        """The misfit test of one positioner part's fit, or None when its σ̂ or ν is not stated.

        Parameters
        ----------
        part : str
            ``top``, ``bottom`` or ``assembly``.
        explained_mm : float
            Scatter per axis carried from elsewhere, mm (see :meth:`ModelError.test`).

        Returns
        -------
        ModelError or None
            :meth:`ModelError.test` of the part's σ̂, ν, σ_t (default
            :data:`DEFAULT_TRACKER_SIGMA_MM`) and lack of fit if stated.
        """
        if part not in self.residual_sigma_mm or part not in self.residual_dof:
            return None
        components = self.residual_components_mm.get(part)
        tip = components[:3] if part == "assembly" and components is not None and components.size == 6 else None
        return ModelError.test(part, self.residual_sigma_mm[part], self.residual_dof[part],
                               self.tracker_sigma_mm.get(part, DEFAULT_TRACKER_SIGMA_MM), explained_mm,
                               self.lack_of_fit.get(part), tip)


@dataclass(frozen=True)
class ErrorSources:
    """What the budget knows about each error source.

    Attributes
    ----------
    parameter_covariance : dict
        ``{"top": (7, 7), "bottom": (7, 7), "assembly": (6, 6)}`` and, when known,
        ``"needle": (6, 6)``, ``"probe": (9, 9)``, in the parameters' units (rad, mm, 1); a
        stage with the load's compliance (10, 10), :data:`COMPLIANT_NAMES` (its ten parameters'
        joint covariance, ``meta["compliance"][stage]["covariance"]``).
        A part left out is not in the budget (``TipErrorBudget.sources`` says so).
    pose_sigma_mm : dict
        ``{"top": σ, "bottom": σ}``: pose scatter of each stage end per axis, mm.
    joint_resolution : ndarray, shape (8,), optional
        One encoder count of each joint (rad or mm); None leaves quantisation out.
    registration : Registration, optional
        The image-to-base registration whose error the budget includes; None: none.
    assumptions : tuple of Assumption
        What was assumed where the inputs said nothing (printed with the budget).
    origin : dict of str to str
        Per part of ``parameter_covariance``, where it came from: an :class:`Origin`
        (``"covariance"``, ``"std"``, ``"tolerances"``, ``"given"``), with
        ``", widened to the leave-one-pose-out sd"`` where that sd was larger.
    fiducial_joints : ndarray, shape (N, 8), optional
        The joints that put this robot's needle tip at the registration's fiducials
        (needle-tip fiducials): the registration then shares the robot's parameter error,
        and the budget propagates the two jointly (module notes).
    model_sigma_mm : dict
        Model error per axis (mm): ``"top"``, ``"bottom"`` at those stage ends, ``"tip"``
        (the assembled robot's at the tip: isotropic, or its rms over ``model_tip_axes_mm``)
        (module notes).
    model_tip_axes_mm : ndarray, shape (3,), optional
        The assembled robot's model error per base axis at the tip, mm (where its fit's
        residual components show it); None: ``model_sigma_mm["tip"]`` on every axis.
    """

    parameter_covariance: dict[str, np.ndarray]
    pose_sigma_mm: dict[str, float]
    joint_resolution: np.ndarray | None = None
    registration: Registration | None = None
    assumptions: tuple[Assumption, ...] = field(default_factory=tuple)
    origin: dict[str, str] = field(default_factory=dict)
    fiducial_joints: np.ndarray | None = None
    model_sigma_mm: dict[str, float] = field(default_factory=dict)
    model_tip_axes_mm: np.ndarray | None = None

    def assumptions_about(self, *, excluding: tuple[Topic, ...] = ()) -> tuple[Assumption, ...]:
        """The assumptions, without those about the topics ``excluding`` names.

        Parameters
        ----------
        excluding : tuple of Topic
            Topics to leave out (compared by identity of the enum member).

        Returns
        -------
        tuple of Assumption
            The rest, in their order.
        """
        return tuple(a for a in self.assumptions if getattr(a, "topic", None) not in excluding)


def _compliance_prior_sd() -> np.ndarray:
    from ..calibration.compliance import compliance_prior_sd
    return compliance_prior_sd()


def _sds(body: dict, names: tuple[str, ...], what: str) -> np.ndarray:
    """The standard deviations ``body[name]`` (file values), each a finite number >= 0, else ConfigError."""
    values = [body[n] for n in names]
    bad = [f"{n} = {v!r}" for n, v in zip(names, values)
           if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0)]
    if bad:
        raise ConfigError(f"{what} must hold finite numbers >= 0, got {', '.join(bad)}")
    return np.array(values, float)


def _covariance(value: Any, names: tuple[str, ...], what: str) -> np.ndarray:
    p = len(names)
    try:
        C = np.asarray(value, float)
    except (TypeError, ValueError):
        raise ConfigError(f"{what} must be a finite {p}x{p} matrix ({', '.join(names)}) of numbers") from None
    if C.shape != (p, p) or not np.all(np.isfinite(C)):
        raise ConfigError(f"{what} must be a finite {p}x{p} matrix ({', '.join(names)}), "
                          f"got shape {C.shape}")
    if not np.allclose(C, C.T, rtol=1e-6, atol=1e-12 * max(1.0, float(np.abs(C).max()))):
        raise ConfigError(f"{what} is not symmetric")
    if np.linalg.eigvalsh(0.5 * (C + C.T)).min() < -1e-9 * max(1.0, float(np.abs(C).max())):
        raise ConfigError(f"{what} is not positive semi-definite")
    return 0.5 * (C + C.T)


def workable_stage_prior(geometry: StageGeometry, sd: np.ndarray) -> tuple[np.ndarray, float]:
    """The tolerance prior of one stage's errors, given that the stage moves through its Δ range.

    A stage whose true singular Δ_s = 2 asin(d1*/r*) lies inside its commanded range jams (the
    scissor cannot pass it): it fails its first protocol, is rejected at commissioning, and no
    plan is ever asked of it. With independent tolerances that is no rare case: the margin
    m(x) = Δ_s − (Δ_max + δθ2 − δθ1), 4.07° by design, has an sd of 3.8° (δd1 ±1.5 mm and δr ±2 mm
    move Δ_s by 2.9° and 1.8°), so 14 % of stages drawn from the tolerances jam, and they are the
    ones whose r/d1, the combination that moves the stage end most, is furthest off. To first
    order (m linear in x, gradient a), the prior N(0, Σ) conditioned on m > 0 has, along Σa, the
    variance of a standard normal truncated below at α = −m₀/√(aᵀΣa):

        Σ' = Σ − (1 − v) Σ a aᵀ Σ / (aᵀ Σ a),   v = 1 + α λ − λ²,   λ = φ(α) / (1 − Φ(α)).

    (Its mean moves by λ √(aᵀΣa) along Σa/(aᵀΣa), a fraction of an sd.) Not the budget's
    default: on robots drawn from the tolerances it brings the mean Mahalanobis² of an
    uncalibrated plan from 2.7 to 3.0, but the errors' tails are heavier than a Gaussian's
    (ρ(Δ) is far from linear in r/d1 there), and the tighter ellipsoid covers 92–93 % instead
    of 93.5–94.5 % (bench/RESULTS.md, "Tip-error budget of an uncalibrated plan"); a study
    can give it (:func:`trusbot.twin.coverage.uncalibrated_trial`).

    Parameters
    ----------
    geometry : StageGeometry
        The designed r, d1 (mm) and the upper Δ limit (rad) that give m₀ and the gradient a.
    sd : ndarray, shape (7,)
        The tolerances, ``StageErrors.NAMES`` order (rad, mm).

    Returns
    -------
    covariance : ndarray, shape (7, 7)
        Σ', ``StageErrors.NAMES`` order and units (rad², mm², rad·mm); the mean shift is
        not applied.
    jam_probability : float
        The share of stages drawn from the tolerances that would jam, 1 − Φ(−α).

    Examples
    --------
    >>> from trusbot.tolerances import ManufacturingTolerances
    >>> C, p = workable_stage_prior(StageGeometry(), ManufacturingTolerances().stage_sd())
    >>> round(p, 3), bool(C[3, 3] < 1.5**2)
    (0.141, True)
    """
    r, d1 = geometry.r_mm, geometry.d1_mm
    root = math.sqrt(1.0 - (d1 / r) ** 2)
    m0 = 2.0 * math.asin(d1 / r) - geometry.delta_limits_rad[1]
    a = np.array([1.0, -1.0, -2.0 * d1 / (r * r * root), 2.0 / (r * root), 0.0, 0.0, 0.0])
    S = np.diag(np.asarray(sd, float) ** 2)
    Sa = S @ a
    s2 = float(a @ Sa)
    alpha = -m0 / math.sqrt(s2)
    lam = float(stats.norm.pdf(alpha) / stats.norm.sf(alpha))
    v = 1.0 + alpha * lam - lam**2
    return S - (1.0 - v) * np.outer(Sa, Sa) / s2, float(stats.norm.cdf(alpha))


def sources_from_calibration(calibration: Calibration, *,
                             tolerances: ManufacturingTolerances = ManufacturingTolerances(),
                             joint_resolution: np.ndarray | None = None,
                             registration: Registration | None = None,
                             pose_sigma_mm: Mapping[str, float] | None = None,
                             fiducial_joints: np.ndarray | None = None) -> ErrorSources:
    """The error sources a calibration file documents, and what is assumed where it is silent.

    Per part (``top``, ``bottom``, ``assembly``, ``needle``, ``probe``), from
    :meth:`CalibrationUncertainty.from_calibration`: the stored covariance (the MAP posterior,
    written by ``calibrate --method map``), else the stored standard deviations (taken as
    uncorrelated), otherwise the manufacturing tolerances (the prior: the part was not
    calibrated by a method that reports its uncertainty, or not at all; said in
    ``assumptions``). Where a leave-one-pose-out sd larger than the model sd of a parameter
    is stored (the needle driver's readings of one positioner pose share its error), the
    covariance is scaled to it, correlations kept. Pose scatter and model error: ``pose_sigma_mm``
    when given (taken as the pose scatter, no misfit test), else from each fit's σ̂ against the
    tracker's σ (module notes), else none (said in ``assumptions``). ``fiducial_joints``: see
    :class:`ErrorSources` (default: the registration's own, :attr:`Registration.fiducial_joints`).

    Parameters
    ----------
    calibration : Calibration
        Read through :meth:`CalibrationUncertainty.from_calibration`; not modified.
    tolerances : ManufacturingTolerances
        The prior sd of every part not stated in the calibration (rad, mm, 1).
    joint_resolution : array_like, 8 values, optional
        One encoder count per joint, ``JOINT_NAMES`` order (rad or mm); None leaves the
        quantisation out (an assumption says so).
    registration : Registration, optional
        The image-to-base registration whose error enters the budget.
    pose_sigma_mm : mapping of str to float, optional
        Pose scatter σ per axis, mm, for ``top`` and/or ``bottom``: taken as given, with no
        misfit test for that stage, and no assembly misfit test at all.
    fiducial_joints : array_like, shape (N, 8), optional
        Joints at the registration's N fiducials (rad, mm); needs ``registration``.

    Returns
    -------
    ErrorSources
        Covariances of all five parts (:data:`ALL_PARTS`), the stages' pose scatter, the
        model error (only the nonzero of ``top``, ``bottom``, ``tip``), the resolution (8,),
        the registration, the fiducial joints and the assumptions made.

    Raises
    ------
    ConfigError
        A stored covariance of the wrong shape, not symmetric or not positive
        semi-definite; fiducial joints of the wrong shape or not one per fiducial.
    """
    known = CalibrationUncertainty.from_calibration(calibration)
    priors = {"top": tolerances.stage_sd(), "bottom": tolerances.stage_sd(),
              "assembly": tolerances.assembly_sd(), "needle": tolerances.needle_sd(),
              "probe": tolerances.probe_sd()}
    covs: dict[str, np.ndarray] = {}
    origin: dict[str, str] = {}
    notes: list[Assumption] = []
    for part in ALL_PARTS:
        topic = Topic(part)
        stated = known.parts.get(part)
        if stated is not None:
            covs[part] = stated.covariance
            origin[part] = str(stated.origin)
            if stated.origin is Origin.STD:
                notes.append(Assumption(f"{part}: no covariance stored, its std taken as uncorrelated", topic))
            if stated.jackknife_sd is not None:
                # readings that share an unmodelled error (one positioner pose for every depth and
                # rotation) make the model sd too small; the leave-one-pose-out sd sees it
                sd = np.sqrt(np.diag(covs[part]))
                widen = np.maximum(1.0, stated.jackknife_sd / np.where(sd > 0, sd, np.inf))
                covs[part] = covs[part] * np.outer(widen, widen)
                origin[part] += ", widened to the leave-one-pose-out sd"
        else:
            covs[part] = np.diag(priors[part] ** 2)
            origin[part] = str(Origin.TOLERANCES)
            calibrated = part in PARTS or bool(np.any(getattr(calibration, part).as_array()))
            notes.append(Assumption(
                f"{part}: no covariance in the calibration, the manufacturing tolerances "
                "(the prior) assumed as its parameter uncertainty"
                + ("" if calibrated else f" (the {part} part is not calibrated: its errors "
                   "are taken as zero)"), topic))
    for stage in ("top", "bottom"):
        # a stage with the load's compliance: the deflected model's ten parameters (tip_jacobians)
        if compliance_of(calibration, stage) is None:
            continue
        if stage in known.compliance_covariance:
            covs[stage] = known.compliance_covariance[stage]
            origin[stage] = f"{Origin.COVARIANCE}, with the compliance"
        else:
            covs[stage] = block_diag(covs[stage], np.diag(_compliance_prior_sd() ** 2))
            origin[stage] += ", the compliance's prior"
            notes.append(Assumption(f"{stage}: the compliance's covariance is not stored: its prior "
                                    "(calibration.compliance_prior_sd) assumed, independent of the errors",
                                    Topic(stage)))
    sigmas: dict[str, float] = {}
    model: dict[str, float] = {}
    for stage in ("top", "bottom"):
        misfit = known.misfit(stage)
        if pose_sigma_mm is not None and stage in pose_sigma_mm:
            sigmas[stage] = float(pose_sigma_mm[stage])
        elif misfit is not None:
            sigmas[stage] = misfit.pose_sigma_mm
            model[stage] = misfit.sigma_mm
            warning = misfit.warning()
            if warning:
                notes.append(Assumption(warning, Topic(stage)))
        elif stage in known.residual_sigma_mm:
            # an older file: σ̂ without its ν, so no test; the excess over the tracker is the robot's
            sigma_t = known.tracker_sigma_mm.get(stage, DEFAULT_TRACKER_SIGMA_MM)
            sigmas[stage] = math.sqrt(max(known.residual_sigma_mm[stage] ** 2 - sigma_t**2, 0.0))
            notes.append(Assumption(f"{stage}: the calibration states its residual σ̂ but not its degrees "
                                    "of freedom: no misfit test; its excess over the tracker's "
                                    f"{sigma_t:g} mm taken as pose scatter", Topic(stage)))
        else:
            sigmas[stage] = 0.0
            notes.append(Assumption(f"{stage}: no residual σ in the calibration, pose scatter not included",
                                    Topic(stage)))
        if not (math.isfinite(sigmas[stage]) and sigmas[stage] >= 0):
            raise ConfigError(f"pose scatter σ of the {stage} stage = {sigmas[stage]} must be >= 0 mm")
    stage_excess = max(math.hypot(sigmas[s], model.get(s, 0.0)) for s in ("top", "bottom"))
    asm = known.misfit("assembly", explained_mm=ASSEMBLY_LEVER * stage_excess)
    tip_axes = None
    if asm is not None and pose_sigma_mm is None:
        model["tip"] = math.hypot(asm.sigma_mm, asm.pose_sigma_mm)
        if asm.axes_mm is not None:
            tip_axes = np.hypot(np.asarray(asm.axes_mm), asm.pose_sigma_mm)
        warning = asm.warning()
        if warning:
            notes.append(Assumption(warning, Topic.ASSEMBLY))
    if joint_resolution is None:
        notes.append(Assumption("encoder resolution not given: quantisation not included", Topic.ENCODERS))
    if registration is None:
        notes.append(Assumption("target given in the base frame: no registration error included",
                                Topic.REGISTRATION))
    fj = None
    if fiducial_joints is None and registration is not None:
        fiducial_joints = registration.fiducial_joints
    if fiducial_joints is not None:
        fj = np.asarray(fiducial_joints, float)
        if registration is None or fj.shape != (registration.n, 8) or not np.all(np.isfinite(fj)):
            raise ConfigError("fiducial_joints must be finite, one row of 8 joints per fiducial of the "
                              f"registration, got shape {fj.shape}")
    elif registration is not None:
        notes.append(Assumption("registration error taken as independent of the robot's (no fiducial joints)",
                                Topic.REGISTRATION))
    res = None if joint_resolution is None else np.asarray(joint_resolution, float).reshape(8)
    return ErrorSources(covs, sigmas, res, registration, tuple(notes), origin, fj,
                        {k: v for k, v in model.items() if v > 0}, tip_axes)
