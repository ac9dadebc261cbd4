"""The load's compliance identified with the kinematic errors, model choice, lack of fit.

Three ideas that belong together (DESIGN.md §11):

- :class:`StageComplianceFitness`: the residuals of the deflected stage model
  (:func:`~trusbot.kinematics.compliance.deflected_stage_fk`, eq. 3 plus the drives'
  elastic twist under the load) in the seven kinematic errors and the three compliance
  parameters (cf_x, cf_y, c_asym) at once, with their Jacobian, for ``lm`` and ``map``
  (:mod:`~trusbot.calibration.least_squares`). InfoPSO and PSO stay kinematic: their
  informative-value groups are the paper's seven errors.
- :func:`lack_of_fit`: pure error from repeated poses and the classical lack-of-fit F-test.
- :func:`cross_validate`: K-fold cross-validation grouped by commanded pose, and the
  choice between the kinematic and the compliance model.

Priors of MAP for the compliance (:func:`compliance_prior_sd`), from physical ranges:
the load is the needle driver's weight share, 0.2–1 kg (2–10 N); a disc's drive train
(a GPX16 planetary gearhead behind a 3:1 timing belt) has a torsional stiffness at the disc
of 50–2000 N·m/rad (a small planetary gearhead's 2–20 N·m/rad at its output times the belt
ratio squared, 9, in series with the belt spans' EA·R² ≈ 10³ N·m/rad; the stiffest-looking
parts are the softest). So c̄|F| lies between 10⁻⁶ and 2·10⁻⁴ rad/mm: the prior is
N(0, (10⁻⁴ rad/mm)²) per component (the direction free), and the drives, identical parts,
differ by N(0, 0.3²) in relative compliance (belt tension ±30 %).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from ..errors import TrusbotError
from ..randomness import RNGLike, as_generator
from ..io.measurements import StageData
from ..kinematics.compliance import StageCompliance, deflected_stage_fk, deflection_jacobian
from ..params import StageErrors, StageGeometry
from .fitness import StageFitness, _Fitness

__all__ = ["StageComplianceFitness", "CompliantStage", "compliance_prior_sd", "replicate_groups",
           "LackOfFit", "lack_of_fit", "CrossValidation", "cross_validate", "fold_assignment",
           "MODELS", "COMPLIANCE_NAMES", "NOT_IDENTIFIABLE"]

#: The model structures a stage or assembly calibration can take (``--model``).
MODELS = ("kinematic", "compliance", "auto")
COMPLIANCE_NAMES = StageCompliance.NAMES

#: What positions cannot tell apart (the module docstring of :mod:`trusbot.kinematics.compliance`).
NOT_IDENTIFIABLE = ("the drives' compliance and the load's magnitude (only c̄·|F| = |(cf_x, cf_y)| is seen); "
                    "a pose-independent compliance of the links (it is δx, δy); c_asym when the load is "
                    "near zero")

#: Prior sd of (cf_x, cf_y, c_asym): rad/mm, rad/mm, 1 (module docstring).
_PRIOR_SD = np.array([1.0e-4, 1.0e-4, 0.3])

#: Label columns that name a commanded pose (``repetition`` does not: it spans the poses).
_POSE_LABELS = ("trace", "point", "pose", "top_point", "bottom_point")

#: |c_asym| a fit may report: beyond it one drive would have no compliance at all.
ASYM_LIMIT = 0.95


def compliance_prior_sd() -> np.ndarray:
    """Prior standard deviations of (cf_x, cf_y, c_asym), shape (3,): rad/mm, rad/mm, 1.

    Returns
    -------
    ndarray, shape (3,)
        (1e-4 rad/mm, 1e-4 rad/mm, 0.3) (module notes), a copy.
    """
    return _PRIOR_SD.copy()


class CompliantStage:
    """The parameter kind of a compliance fit: the seven stage errors, then cf_x, cf_y, c_asym.

    ``from_array`` gives the kinematic part (a :class:`StageErrors`); :func:`split` both.
    """

    NAMES = StageErrors.NAMES + StageCompliance.NAMES
    UNITS = StageErrors.UNITS + StageCompliance.UNITS

    @staticmethod
    def from_array(x: np.ndarray) -> StageErrors:
        """The kinematic part of a parameter vector.

        Parameters
        ----------
        x : array_like, 10 values (at least 7)
            ``NAMES`` order: the seven stage errors (rad, mm) first.

        Returns
        -------
        StageErrors
            Its first seven values; the compliance is dropped (see :meth:`split`).
        """
        return StageErrors.from_array(np.asarray(x, float).reshape(-1)[:7])

    @staticmethod
    def split(x: np.ndarray) -> tuple[StageErrors, StageCompliance]:
        """(kinematic errors, compliance) of a 10-vector, c_asym clipped to ±:data:`ASYM_LIMIT`.

        Parameters
        ----------
        x : array_like, 10 values
            ``NAMES`` order: seven stage errors (rad, mm), cf_x, cf_y (rad/mm), c_asym (1).

        Returns
        -------
        errors : StageErrors
            The first seven.
        compliance : StageCompliance
            The last three, c_asym clipped to [−0.95, 0.95].
        """
        x = np.asarray(x, float).reshape(-1)
        c = x[7:10].copy()
        c[2] = float(np.clip(c[2], -ASYM_LIMIT, ASYM_LIMIT))
        return StageErrors.from_array(x[:7]), StageCompliance.from_array(c)


class StageComplianceFitness(_Fitness):
    """Eq. (7) for the deflected stage model: residuals in ten parameters.

    Parameters
    ----------
    data : StageData
        M commanded joints (rad) and tracked stage ends (mm), stage frame.
    geometry : StageGeometry
        The designed r, d1, d2 (mm) the errors are added to.

    Notes
    -----
    residual_i = f*(θ_i; x_kin) + J(θ_i) W Jᵀ(θ_i) g − P_i, x = (x_kin, cf_x, cf_y, c_asym).
    The Jacobian is :func:`stage_residual_jacobian`'s seven kinematic columns (the rigid
    part, analytic) plus :func:`~trusbot.kinematics.compliance.deflection_jacobian`.
    """

    n_params = 10

    def __init__(self, data: StageData, geometry: StageGeometry = StageGeometry()) -> None:
        self.rigid = StageFitness(data, geometry)
        self.joints = self.rigid.joints
        self.measured = self.rigid.measured
        self.geometry = geometry

    def __len__(self) -> int:
        return self.joints.shape[0]

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Model minus measurement, shape (..., M, 2), for parameters ``x`` (..., 10).

        Parameters
        ----------
        x : array_like, shape (..., 10)
            :class:`CompliantStage` order: stage errors (rad, mm), cf_x, cf_y (rad/mm), c_asym.

        Returns
        -------
        ndarray, shape (..., M, 2), mm
            Deflected eq. (3) minus the measurement per pose; NaN where the geometry is
            impossible. c_asym is used as given (not clipped).
        """
        x = np.asarray(x, float)
        if x.shape == (10,):
            with np.errstate(invalid="ignore"):
                return (deflected_stage_fk(self.joints, self.geometry, x[:7], x[7:])
                        - self.measured)
        xb = x[..., None, :]
        with np.errstate(invalid="ignore"):
            return deflected_stage_fk(self.joints, self.geometry, xb[..., :7], xb[..., 7:]) - self.measured

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """∂residuals/∂x, shape (M, 2, 10).

        Parameters
        ----------
        x : array_like, 10 values
            The parameters the derivative is taken at.

        Returns
        -------
        ndarray, shape (M, 2, 10)
            mm/rad (δθ1, δθ2), mm/mm (lengths, offsets), mm per rad/mm (cf_x, cf_y), mm (c_asym).
        """
        x = np.asarray(x, float).reshape(10)
        rigid = self.rigid.jacobian(x[:7])
        elastic = deflection_jacobian(self.joints, self.geometry, x[:7], x[7:])
        elastic[..., :7] += rigid
        return elastic


# ---------------------------------------------------------------------------------- replicates
def replicate_groups(joints: np.ndarray, extra: dict | None = None) -> np.ndarray:
    """Which rows repeat one commanded pose: a group index per row, shape (n,).

    Rows with the same ``trace`` and ``point`` labels (the paper's protocol; any label
    column but ``repetition``), or else with equal commanded joints (to 10⁻⁹ rad), are
    replicates of one pose.

    Parameters
    ----------
    joints : array_like, shape (n, ...), rad
        Commanded joints, one row per measurement (stage (n, 2), assembly (n, 4)).
    extra : dict of str to list, optional
        A data file's extra columns; only ``trace``, ``point``, ``pose``, ``top_point``,
        ``bottom_point`` are read.

    Returns
    -------
    ndarray of int, shape (n,)
        0 … m − 1, numbered in the sorted order of the labels (or of the joints written to
        9 decimals); rows of one group share the index.
    """
    q = np.asarray(joints, float)
    labels = {k: v for k, v in (extra or {}).items() if k in _POSE_LABELS}
    if labels:
        keys = ["|".join(str(v) for v in row) for row in zip(*(labels[k] for k in sorted(labels)))]
    else:
        keys = ["|".join(f"{v:.9f}" for v in row) for row in q.reshape(q.shape[0], -1)]
    _, groups = np.unique(np.array(keys), return_inverse=True)  # deterministic: sorted keys
    return groups.reshape(-1)


@dataclass(frozen=True)
class LackOfFit:
    """Pure error (repeatability) and lack of fit of a calibration's residuals.

    Attributes
    ----------
    pure_error_mm : tuple of float
        σ per residual component (x, y of a stage; tip x, y, z and T2 x, y, z of the assembly)
        from the scatter of each pose's replicates about their mean, mm.
    lack_of_fit_mm : tuple of float
        Per component, the rms over poses of the systematic error left (the part of the
        pose means' scatter the repeatability does not explain), mm; 0 where none.
    lack_of_fit_p : float
        p-value of the classical F-test of lack of fit, F = MS_lof / MS_pe.
    f_statistic : float
        F = MS_lof / MS_pe (inf when the pure error is zero).
    dof_pure, dof_lack : float
        Degrees of freedom of the pure error, Σ(n_g − 1)·k, and of the lack of fit, m·k − p.
    residual_mm : float
        The fit's average error (rms of the residual norm per pose), mm.
    n_poses, n_rows : int
        Distinct commanded poses m and measurements n.
    lack_of_fit_total_mm : float
        sqrt(Σ_k lack_of_fit_mm²), mm: the systematic error's norm (what :meth:`describe` names).
    """

    pure_error_mm: tuple[float, ...]
    lack_of_fit_mm: tuple[float, ...]
    lack_of_fit_p: float
    f_statistic: float
    dof_pure: float
    dof_lack: float
    residual_mm: float
    n_poses: int
    n_rows: int

    @property
    def pure_error_total_mm(self) -> float:
        """The repeatability's share of the average error: sqrt(Σ σ_k²), mm.

        Returns
        -------
        float
            The norm of ``pure_error_mm``, mm.
        """
        return float(np.sqrt(np.sum(np.square(self.pure_error_mm))))

    @property
    def lack_of_fit_axis_mm(self) -> float:
        """The systematic error's rms per axis, sqrt(mean_k lack_of_fit_mm²), mm (the budget's term).

        Returns
        -------
        float
            mm; what :meth:`to_dict` writes under ``lack_of_fit_mm``.
        """
        return float(np.sqrt(np.mean(np.square(self.lack_of_fit_mm))))

    @property
    def lack_of_fit_total_mm(self) -> float:
        return float(np.sqrt(np.sum(np.square(self.lack_of_fit_mm))))

    @property
    def systematic(self) -> bool:
        """Whether the lack of fit is significant at 1 %.

        Returns
        -------
        bool
            ``lack_of_fit_p < 0.01``.
        """
        return self.lack_of_fit_p < 0.01

    def describe(self) -> str:
        """The verdict in words, e.g. "0.08 mm of the 0.46 mm left is repeatability; ...".

        Returns
        -------
        str
            The repeatability against the average error (mm), and whether the rest is
            systematic with the F-test's p.
        """
        pe, res = self.pure_error_total_mm, self.residual_mm
        p = self.lack_of_fit_p
        ptxt = "p < 1e-6" if p < 1e-6 else f"p = {p:.2g}"
        head = (f"{pe:.3g} mm of the {res:.3g} mm left is repeatability (from {self.n_rows} readings "
                f"of {self.n_poses} poses)")
        if self.systematic:
            return (f"{head}; the rest ({self.lack_of_fit_total_mm:.3g} mm) is systematic ({ptxt}): "
                    "a better model could remove it")
        return f"{head}; the rest is not significantly systematic ({ptxt}): no model can remove it"

    def to_dict(self) -> dict:
        """JSON form.

        Returns
        -------
        dict
            The fields, with ``lack_of_fit_mm`` the per-axis rms
            (:attr:`lack_of_fit_axis_mm`, a float, mm) and the per-component tuple under
            ``lack_of_fit_mm_per_axis``; ``summary`` is :meth:`describe`.
        """
        return {"pure_error_mm": list(self.pure_error_mm), "lack_of_fit_mm": self.lack_of_fit_axis_mm,
                "lack_of_fit_mm_per_axis": list(self.lack_of_fit_mm),
                "lack_of_fit_p": self.lack_of_fit_p, "f_statistic": self.f_statistic,
                "dof_pure": self.dof_pure, "dof_lack": self.dof_lack, "residual_mm": self.residual_mm,
                "n_poses": self.n_poses, "n_rows": self.n_rows, "summary": self.describe()}


def lack_of_fit(residuals: np.ndarray, groups: np.ndarray, n_params: float) -> LackOfFit | None:
    """Pure error and the lack-of-fit F-test of residuals (n, k) with replicate groups (n,).

    Parameters
    ----------
    residuals : ndarray, shape (n, k), mm
        Model minus measurement (unweighted).
    groups : ndarray of int, shape (n,)
        :func:`replicate_groups`.
    n_params : float
        Parameters fitted (MAP: the effective number).

    Returns
    -------
    LackOfFit or None
        None when no pose is repeated or there are no degrees of freedom for lack of fit.

    Notes
    -----
    SS_pe = Σ_g Σ_i |r_i − r̄_g|², SS_lof = Σ_g n_g |r̄_g|² (together the SSR);
    F = (SS_lof / (m k − p)) / (SS_pe / ((n − m) k)), p-value of F(m k − p, (n − m) k).
    Per component, lack_of_fit_mm = sqrt(max(0, SS_lof,k − (m − p/k) σ_pe,k²) / n).
    """
    from scipy.stats import f as f_dist

    r = np.asarray(residuals, float)
    g = np.asarray(groups).reshape(-1)
    n, k = r.shape
    _, g, counts = np.unique(g, return_inverse=True, return_counts=True)
    m = counts.size
    dof_pure = float((n - m) * k)
    dof_lack = float(m * k - n_params)
    if dof_pure <= 0 or dof_lack <= 0:
        return None
    means = np.zeros((m, k))
    np.add.at(means, g, r)
    means /= counts[:, None]
    ss_pe_k = np.sum((r - means[g]) ** 2, axis=0)
    ss_lof_k = np.sum(counts[:, None] * means**2, axis=0)
    sigma2_k = ss_pe_k / (n - m)
    ms_pe = float(ss_pe_k.sum()) / dof_pure
    ms_lof = float(ss_lof_k.sum()) / dof_lack
    F = ms_lof / ms_pe if ms_pe > 0 else math.inf
    p = float(f_dist.sf(F, dof_lack, dof_pure)) if math.isfinite(F) else 0.0
    systematic = np.sqrt(np.maximum(0.0, ss_lof_k - (m - n_params / k) * sigma2_k) / n)
    return LackOfFit(pure_error_mm=tuple(float(v) for v in np.sqrt(sigma2_k)),
                     lack_of_fit_mm=tuple(float(v) for v in systematic), lack_of_fit_p=p,
                     f_statistic=float(F), dof_pure=dof_pure, dof_lack=dof_lack,
                     residual_mm=float(np.sqrt(np.mean(np.sum(r * r, axis=1)))), n_poses=int(m),
                     n_rows=int(n))


# ---------------------------------------------------------------------------------- model choice
def fold_assignment(groups: np.ndarray, k: int = 5, rng: RNGLike = 0) -> np.ndarray:
    """Fold index per row (n,): whole replicate groups in one fold, groups shuffled by ``rng``
    (a seed or a Generator, :mod:`trusbot.randomness`).

    Parameters
    ----------
    groups : array_like, shape (n,)
        Replicate group per row (:func:`replicate_groups`).
    k : int
        Number of folds.
    rng : int, numpy.random.Generator or None
        Shuffles the groups (0: the same folds every time).

    Returns
    -------
    ndarray of int, shape (n,)
        0 … k − 1; the shuffled groups are dealt round-robin, so fold sizes in groups
        differ by at most one.

    Raises
    ------
    TrusbotError
        Fewer than ``k`` distinct groups.
    """
    g = np.asarray(groups).reshape(-1)
    uniq = np.unique(g)
    if uniq.size < k:
        raise TrusbotError(f"cross-validation needs at least {k} distinct poses, got {uniq.size}")
    order = as_generator(rng).permutation(uniq.size)
    fold_of_group = np.empty(uniq.size, int)
    fold_of_group[order] = np.arange(uniq.size) % k
    return fold_of_group[np.searchsorted(uniq, g)]


@dataclass(frozen=True)
class CrossValidation:
    """K-fold cross-validation of the models, grouped by commanded pose, and the choice.

    Attributes
    ----------
    models : tuple of str
        ``("kinematic", "compliance")``.
    fold_rms_mm : dict of str to list of float
        Held-out rms (of the point error's norm) per model and fold, mm.
    held_out_rms_mm : dict of str to float
        Pooled over all held-out rows, mm.
    spread_mm : dict of str to float
        Fold-to-fold standard deviation per model, mm.
    chosen : str
        The model chosen (one of ``models``).
    reason : str
        Why, with the numbers.
    k : int
        Folds.
    """

    models: tuple[str, ...]
    fold_rms_mm: dict
    held_out_rms_mm: dict
    spread_mm: dict
    chosen: str
    reason: str
    k: int
    improvement_mm: float = 0.0
    threshold_mm: float = 0.0
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON form.

        Returns
        -------
        dict
            The fields (mm where named so) and ``grouped_by``; ``extra`` is left out.
        """
        return {"k": self.k, "grouped_by": "commanded pose", "models": list(self.models),
                "fold_rms_mm": self.fold_rms_mm, "held_out_rms_mm": self.held_out_rms_mm,
                "spread_mm": self.spread_mm, "improvement_mm": self.improvement_mm,
                "threshold_mm": self.threshold_mm, "chosen": self.chosen, "reason": self.reason}


def cross_validate(fit_predict: Callable[[str, np.ndarray, np.ndarray], np.ndarray],
                   groups: np.ndarray, *, k: int = 5, rng: RNGLike = 0,
                   models: Sequence[str] = ("kinematic", "compliance"),
                   min_gain: float = 0.02) -> CrossValidation:
    """Grouped K-fold cross-validation of two models and the choice between them.

    Parameters
    ----------
    fit_predict : callable
        ``fit_predict(model, train_rows, test_rows)`` → the held-out point errors (n_test, c), mm.
    groups : ndarray of int, shape (n,)
        :func:`replicate_groups`: the repetitions of a pose fall in one fold.
    k : int
        Folds.
    rng : int, numpy.random.Generator or None
        Shuffles the poses into folds (:mod:`trusbot.randomness`; 0: the same folds every time).
    models : (simpler, richer)
        The two model names passed to ``fit_predict``.
    min_gain : float
        The smallest gain, as a fraction of the simpler model's held-out rms, worth the richer
        model's extra parameters (2 %).

    Returns
    -------
    CrossValidation
        Per-fold and pooled held-out rms (mm), the choice and its reason; the simpler model
        when the richer one's gain is not finite.

    Notes
    -----
    The richer model is chosen only if its held-out rms is lower in the mean over folds by
    more than t₀.₉₇₅(k − 1) standard errors of the per-fold differences (a paired one-sided
    test at 2.5 %: better by more than the fold-to-fold noise of the comparison) and by more
    than ``min_gain`` of the simpler model's rms. Without the floor, on data with no load
    (the ``ideal`` twin) the richer model won by 0.8 % (10⁻⁴ mm: encoder quantisation it
    can bend to) in 1 of 12 stage fits.
    """
    from scipy.stats import t as t_dist

    folds = fold_assignment(groups, k, rng)
    per_fold: dict[str, list[float]] = {m: [] for m in models}
    sq: dict[str, float] = dict.fromkeys(models, 0.0)
    rows = np.arange(folds.size)
    for f in range(k):
        test, train = rows[folds == f], rows[folds != f]
        for m in models:
            err = np.asarray(fit_predict(m, train, test), float)
            e2 = np.sum(err * err, axis=-1)
            per_fold[m].append(float(np.sqrt(np.mean(e2))))
            sq[m] += float(np.sum(e2))
    pooled = {m: float(np.sqrt(sq[m] / folds.size)) for m in models}
    spread = {m: float(np.std(per_fold[m], ddof=1)) for m in models}
    simple, rich = models[0], models[1]
    d = np.array(per_fold[simple]) - np.array(per_fold[rich])
    gain = float(d.mean())
    se = float(d.std(ddof=1) / np.sqrt(k))
    noise = float(t_dist.ppf(0.975, k - 1) * se)
    floor = min_gain * float(np.mean(per_fold[simple]))
    threshold = max(noise, floor)
    if not np.isfinite(gain):
        chosen = simple
        reason = f"the {rich} model could not be fitted on every fold: {simple} kept"
    elif gain > threshold:
        chosen = rich
        reason = (f"{rich}: it predicts held-out poses at {pooled[rich]:.3g} mm against {pooled[simple]:.3g} mm "
                  f"({100 * gain / np.mean(per_fold[simple]):.0f} % better per fold, {gain:.3g} mm, more "
                  f"than the fold-to-fold noise of the difference, {noise:.2g} mm, and than "
                  f"{100 * min_gain:g} % of the {simple} model's rms)")
    else:
        chosen = simple
        reason = (f"{simple}: the {rich} model predicts held-out poses at {pooled[rich]:.3g} mm against "
                  f"{pooled[simple]:.3g} mm, a gain of {gain:.2g} mm per fold, not more than the "
                  f"fold-to-fold noise of the difference ({noise:.2g} mm) and {100 * min_gain:g} % "
                  f"of the {simple} model's rms ({floor:.2g} mm)")
    return CrossValidation(models=tuple(models), fold_rms_mm=per_fold, held_out_rms_mm=pooled,
                           spread_mm=spread, chosen=chosen, reason=reason, k=k, improvement_mm=gain,
                           threshold_mm=threshold)
