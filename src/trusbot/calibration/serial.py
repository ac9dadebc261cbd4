"""Serial calibration of the probe manipulator and the needle driver.

The paper only says that the two serial parts "can be calibrated by the DH method and least
squares". We use the error models of :class:`~trusbot.params.ProbeErrors` (9 parameters) and
:class:`~trusbot.params.NeedleErrors` (6): small deviations of a nominal product of
exponentials (a revolute and a prismatic joint), each parameter with one physical meaning and a
manufacturing tolerance, which DH parameters would not give for two coaxial joints (DH is
singular for parallel axes). Residuals are model minus tracker reading, mm:

- **probe**: r_i = probe_point(m, α_i, s_i; x) − M_i for a tracker marker fixed at m in the
  probe frame {P} (its nominal position known, its true one to a few mm): the marker's three
  coordinates are fitted as nuisance parameters beside the nine probe errors;
- **needle**, on the measured guide line (files with the guide columns, the twin's protocol):
  at each positioner pose k the tracker read T2 and the guide-line point G ``tip_distance_mm``
  beyond it (needle retracted). The true T2_k, G_k are fitted as nuisance parameters (flat prior)
  with their own residuals T2_k − ins_k and G_k − guide_k beside the tip's
  r_i = needle_tip(T1_k, T2_k, s_i, φ_i; x) − tip_i (T1_k = 2·T2_k − G_k: the guide direction
  G_k − T2_k). The needle errors are then relative to the measured guide: the positioner's pose
  errors (sag, backlash, repeatability, which no positioner model holds) cancel, and the
  guide's own tracker noise, common to a pose's readings, is in the covariance
  (:class:`GuideNeedleFitness`);
- **needle**, on the positioner model (files without them): r_i = needle_tip(T1_i, T2_i, s_i,
  φ_i; x) − tip_i, T1 and T2 from the calibrated positioner (the stage and assembly errors of a
  calibration file); the positioner's unmodeled pose errors are common to a pose's readings and
  the model sd understate them (:func:`pose_jackknife_std` sees them).

Identifiability is computed, not asserted (:func:`identifiability`): the tolerance-scaled
Jacobian's exact null directions name the parameters the data cannot determine. For the
probe these are ``dalpha`` (a rotation zero offset turns the marker about the axis, exactly as
moving the marker by the same angle would) and ``ds`` (a translation zero offset moves the
marker along the translation direction, exactly as the marker's height and the axis offset
would). ``lm`` then fits the identifiable set only and holds the others at 0; ``map`` fits all
with the tolerance priors, and the unidentifiable ones keep their prior (mean 0, posterior sd
= prior sd, reported as computed). The marker's prior is flat: nothing but the data says where
it is.

The fitting is :func:`~trusbot.calibration.least_squares.fit_lm` and
:func:`~trusbot.calibration.least_squares.fit_map` (the stage calibration's), on the
analytic Jacobians of :mod:`trusbot.kinematics.probe` and :mod:`trusbot.kinematics.needle`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError, TrusbotError
from ..io.measurements import NeedleData, ProbeData
from ..kinematics.assembly import stage_end_points
from ..kinematics.needle import needle_tip, needle_tip_axis_jacobian, needle_tip_jacobian
from ..kinematics.probe import probe_frame, probe_point, probe_point_jacobian
from ..params import Calibration, NeedleErrors, ProbeErrors, ProbeGeometry, RobotGeometry
from ..protocols import DEFAULT_MARKER_MM
from .calibrate import CalibrationOptions
from .fitness import average_error_mm
from .identifiability import Observability, covariance_report, observability
from .least_squares import LSFit, fit_lm, fit_map
from .methods import SERIAL_METHODS
from .result import CalibrationResult

__all__ = ["SERIAL_METHODS", "MARKER_NAMES", "MARKER_SD_MM", "NULL_RTOL", "UNMODELED_FACTOR", "ProbeFitness",
           "NeedleFitness", "GuideNeedleFitness", "NEEDLE_REFERENCES", "guide_pose_groups", "Identifiability",
           "identifiability", "probe_identifiability",
           "needle_identifiability", "SerialCalibrationResult", "calibrate_probe", "calibrate_needle",
           "pose_jackknife_std"]

#: The marker's coordinates in {P}, the probe calibration's nuisance parameters (mm).
MARKER_NAMES = ("marker_x_mm", "marker_y_mm", "marker_z_mm")
#: How well the marker's mounting is known, mm (1 σ per axis): the scale of its columns in the
#: identifiability analysis (MAP gives it no prior).
MARKER_SD_MM = 5.0
#: A fit whose residual σ exceeds this many times the tracker's σ warns that the model misses
#: an effect (its standard deviations then understate the uncertainty).
UNMODELED_FACTOR = 5.0
#: What the needle calibration refers the tip to (``reference`` of :func:`calibrate_needle`).
NEEDLE_REFERENCES = ("auto", "guide", "positioner")
#: A singular value of the tolerance-scaled Jacobian below this fraction of the largest is a
#: null direction (the data cannot see it at all; rounding leaves ~1e-15).
NULL_RTOL = 1e-8


class _SerialFitness:
    """Residuals (N, 3) of a serial model over a batch, for the free parameters of a full vector.

    ``full`` (P_all,) holds the values of the parameters that are not free; the free ones come
    from ``x``. ``__call__`` is the mean squared residual norm (mm², as eq. 7), +inf where
    undefined.
    """

    names: tuple[str, ...]

    def __init__(self, free: np.ndarray | None, fixed: np.ndarray | None, n_all: int) -> None:
        self.n_all = int(n_all)
        self.free = np.arange(n_all) if free is None else np.asarray(free, int)
        self.fixed = np.zeros(n_all) if fixed is None else np.asarray(fixed, float).reshape(n_all)
        self.n_params = int(self.free.size)

    def full(self, x: np.ndarray) -> np.ndarray:
        """The full parameter vector(s) (..., P_all) of free values ``x`` (..., n_params)."""
        x = np.asarray(x, float)
        out = np.broadcast_to(self.fixed, x.shape[:-1] + self.fixed.shape).copy()
        out[..., self.free] = x
        return out

    def full_residuals(self, X: np.ndarray) -> np.ndarray:
        raise NotImplementedError(f"{type(self).__name__} defines no residuals")

    def full_jacobian(self, X: np.ndarray) -> np.ndarray:
        raise NotImplementedError(f"{type(self).__name__} defines no Jacobian")

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Model minus measurement, shape (..., N, 3), mm, for free parameters ``x`` (..., n_params)."""
        return self.full_residuals(self.full(x))

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """∂residuals/∂x, shape (N, 3, n_params), analytic."""
        return self.full_jacobian(self.full(np.asarray(x, float).reshape(self.n_params)))[..., self.free]

    def __call__(self, X: np.ndarray) -> np.ndarray:
        r = self.residuals(X)
        value = np.mean(np.sum(r * r, axis=-1), axis=-1)
        return np.where(np.isfinite(value), value, np.inf)


class ProbeFitness(_SerialFitness):
    """Residuals of the probe model: the marker's predicted minus measured position, mm.

    The full parameter vector (12,) is the nine :class:`~trusbot.params.ProbeErrors` (rad, mm,
    1) followed by the marker's offsets from its nominal position in {P} (mm, :data:`MARKER_NAMES`).

    Parameters
    ----------
    data : ProbeData
    probe : ProbeGeometry
    marker_mm : (3,) array_like
        Nominal marker position in {P}, mm.
    free : array_like of int, optional
        Indices (into the 12) of the parameters ``x`` holds (default all).
    fixed : array_like, shape (12,), optional
        Values of the other parameters (default 0).
    """

    names = ProbeErrors.NAMES + MARKER_NAMES

    def __init__(self, data: ProbeData, probe: ProbeGeometry = ProbeGeometry(),
                 marker_mm=DEFAULT_MARKER_MM, free=None, fixed=None) -> None:
        super().__init__(free, fixed, 12)
        self.alpha = np.asarray(data.joints[:, 0], float)
        self.s = np.asarray(data.joints[:, 1], float)
        self.measured = np.asarray(data.marker_mm, float)
        self.probe = probe
        self.marker_mm = np.asarray(marker_mm, float).reshape(3)

    def __len__(self) -> int:
        return self.alpha.size

    def full_residuals(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, float)[..., None, :]  # (..., 1, 12) against the N poses
        marker = self.marker_mm + X[..., 9:12]
        return probe_point(marker, self.alpha, self.s, probe=self.probe, errors=X[..., 0:9]) - self.measured

    def full_jacobian(self, X: np.ndarray) -> np.ndarray:
        """(N, 3, 12): the probe errors' columns (analytic) and the marker's (the rotation R)."""
        X = np.asarray(X, float).reshape(12)
        marker = self.marker_mm + X[9:12]
        J = np.empty((len(self), 3, 12))
        J[..., 0:9] = probe_point_jacobian(marker, self.alpha, self.s, probe=self.probe, errors=X[0:9])
        J[..., 9:12] = probe_frame(self.alpha, self.s, probe=self.probe, errors=X[0:9])[0]
        return J


class NeedleFitness(_SerialFitness):
    """Residuals of the needle-driver model: the tip's predicted minus measured position, mm.

    T1 and T2 come from the positioner joints through ``calibration`` (its stage and assembly
    errors), once.

    Parameters
    ----------
    data : NeedleData
    geometry : RobotGeometry
    calibration : Calibration, optional
        The calibrated positioner (nominal when omitted).
    free, fixed : as :class:`ProbeFitness` (over the six needle errors).
    """

    names = NeedleErrors.NAMES

    def __init__(self, data: NeedleData, geometry: RobotGeometry = RobotGeometry(),
                 calibration: Calibration | None = None, free=None, fixed=None) -> None:
        super().__init__(free, fixed, 6)
        self.t1, self.t2 = stage_end_points(data.positioner, geometry, calibration)
        self.rotation = np.asarray(data.needle[:, 0], float)
        self.insertion = np.asarray(data.needle[:, 1], float)
        self.measured = np.asarray(data.tip_mm, float)
        with np.errstate(all="ignore"):
            undefined = ~np.all(np.isfinite(self.t1) & np.isfinite(self.t2), axis=-1)
        if undefined.any():
            raise TrusbotError(
                f"the positioner calibration is not defined at {int(undefined.sum())} of "
                f"{undefined.size} needle poses (an impossible stage geometry): recalibrate the stages")

    def __len__(self) -> int:
        return self.rotation.size

    def full_residuals(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, float)[..., None, :]
        return needle_tip(self.t1, self.t2, self.insertion, self.rotation, X) - self.measured

    def full_jacobian(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, float).reshape(6)
        return np.broadcast_to(needle_tip_jacobian(self.t1, self.t2, self.insertion, self.rotation, X),
                               (len(self), 3, 6)).copy()


def guide_pose_groups(data: NeedleData) -> np.ndarray:
    """Index (N,) of each row's measured guide line (rows with the same six guide values)."""
    if data.ins_mm is None or data.guide_mm is None:
        raise ConfigError("these needle measurements have no measured guide line (ins_*, guide_* columns)")
    _, index = np.unique(np.column_stack([data.ins_mm, data.guide_mm]), axis=0, return_inverse=True)
    return index.reshape(-1)


class GuideNeedleFitness(_SerialFitness):
    """Residuals of the needle-driver model on the measured guide line, mm.

    The full parameter vector (6 + 6K,) is the six :class:`~trusbot.params.NeedleErrors`, then
    the K guide lines' true T2 minus its reading (K × 3, pose by pose), then the guide point's
    (K × 3). The residual rows (N + 2K, 3) are the N tips (model − reading), then the K T2 and
    the K guide-point rows (true − reading): all tracker readings of one noise.
    ``__call__`` is the mean squared residual norm over the tips alone (the tip's average error).

    Parameters
    ----------
    data : NeedleData
        With ``ins_mm`` and ``guide_mm``; a pose is a distinct set of guide values.
    free, fixed : as :class:`ProbeFitness` (over the 6 + 6K parameters).
    """

    names = NeedleErrors.NAMES

    def __init__(self, data: NeedleData, free=None, fixed=None) -> None:
        self.pose = guide_pose_groups(data)
        self.n_poses = int(self.pose.max()) + 1
        super().__init__(free, fixed, 6 + 6 * self.n_poses)
        first = np.unique(self.pose, return_index=True)[1]
        assert data.ins_mm is not None and data.guide_mm is not None
        self.ins = np.asarray(data.ins_mm, float)[first]      # (K, 3) readings of T2
        self.guide = np.asarray(data.guide_mm, float)[first]  # (K, 3) readings of the guide point
        self.rotation = np.asarray(data.needle[:, 0], float)
        self.insertion = np.asarray(data.needle[:, 1], float)
        self.measured = np.asarray(data.tip_mm, float)

    def __len__(self) -> int:
        return self.rotation.size

    def _lines(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """True T2 and guide point per pose (..., K, 3) of full vectors X (..., 6 + 6K)."""
        k = self.n_poses
        t2 = self.ins + X[..., 6:6 + 3 * k].reshape(X.shape[:-1] + (k, 3))
        g = self.guide + X[..., 6 + 3 * k:].reshape(X.shape[:-1] + (k, 3))
        return t2, g

    def full_residuals(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, float)
        t2, g = self._lines(X)
        t2r, gr = t2[..., self.pose, :], g[..., self.pose, :]
        tip = needle_tip(2.0 * t2r - gr, t2r, self.insertion, self.rotation, X[..., None, 0:6]) - self.measured
        return np.concatenate([tip, t2 - self.ins, g - self.guide], axis=-2)

    def full_jacobian(self, X: np.ndarray) -> np.ndarray:
        """(N + 2K, 3, 6 + 6K), analytic: the needle errors' columns and each pose's T2 and G.

        The tip depends on G only through u = (G − T2)/|G − T2|:
        ∂tip/∂G = ∂tip/∂u · (I − u uᵀ)/|G − T2| and ∂tip/∂T2 = I − ∂tip/∂G.
        """
        X = np.asarray(X, float).reshape(self.n_all)
        k, n = self.n_poses, len(self)
        t2, g = self._lines(X)
        t2r, gr = t2[self.pose], g[self.pose]
        J = np.zeros((n + 2 * k, 3, self.n_all))
        J[:n, :, 0:6] = needle_tip_jacobian(2.0 * t2r - gr, t2r, self.insertion, self.rotation, X[0:6])
        p = gr - t2r
        ell = np.linalg.norm(p, axis=-1)[:, None, None]
        u = p / ell[..., 0]
        du_dg = (np.eye(3) - u[:, :, None] * u[:, None, :]) / ell
        d_g = needle_tip_axis_jacobian(u, self.insertion, self.rotation, X[0:6]) @ du_dg
        rows = np.arange(n)
        for c in range(3):
            J[rows, :, 6 + 3 * self.pose + c] = np.eye(3)[:, c] - d_g[:, :, c]
            J[rows, :, 6 + 3 * (k + self.pose) + c] = d_g[:, :, c]
            J[n + np.arange(k), c, 6 + 3 * np.arange(k) + c] = 1.0
            J[n + k + np.arange(k), c, 6 + 3 * (k + np.arange(k)) + c] = 1.0
        return J

    def __call__(self, X: np.ndarray) -> np.ndarray:
        r = self.residuals(X)[..., :len(self), :]
        value = np.mean(np.sum(r * r, axis=-1), axis=-1)
        return np.where(np.isfinite(value), value, np.inf)


@dataclass(frozen=True)
class Identifiability:
    """What a set of poses can determine, computed from the tolerance-scaled Jacobian.

    Attributes
    ----------
    names : tuple of str
        All parameters (for the probe, the nine errors and the marker's three coordinates).
    observability : Observability
        Of all parameters (its condition number is infinite when some are not identifiable).
    identifiable : tuple of str
        The set least squares fits.
    not_identifiable : list of dict
        For each parameter the data cannot see: ``parameter``, ``singular_value`` (of its null
        direction, relative to the largest), ``combination`` (the null direction through it,
        ``{name: weight}`` in tolerance-scaled units) and ``trades_with`` (the other parameters
        of that direction, weight ≥ 0.01).
    fitted_observability : Observability
        Of the identifiable set alone: its condition number justifies the protocol.
    """

    names: tuple[str, ...]
    observability: Observability
    identifiable: tuple[str, ...]
    not_identifiable: list
    fitted_observability: Observability

    def to_dict(self) -> dict:
        return {"identifiable": list(self.identifiable), "not_identifiable": self.not_identifiable,
                "all_parameters": self.observability.to_dict(),
                "identifiable_set": self.fitted_observability.to_dict()}

    def warning(self) -> str | None:
        """A sentence naming the parameters these data cannot determine, or None."""
        if not self.not_identifiable:
            return None
        parts = []
        for item in self.not_identifiable:
            others = ", ".join(item["trades_with"]) or "nothing else"
            parts.append(f"{item['parameter']} (trades exactly with {others}; null singular value "
                         f"{item['singular_value']:.2g} of the largest)")
        return "not identifiable from these measurements: " + "; ".join(parts)


def identifiability(jacobian: np.ndarray, scale: np.ndarray, names: tuple[str, ...],
                    candidates: tuple[str, ...] | None = None, *, rtol: float = NULL_RTOL
                    ) -> Identifiability:
    """Name the parameters a Jacobian (N, k, p) cannot determine, and the set it can.

    The columns are scaled by ``scale`` (tolerances, rad/mm) so that they compare. While the
    scaled Jacobian of the remaining columns has singular values below ``rtol`` × the
    largest, the candidate with the largest component in that null space is declared not
    identifiable and its column removed; the null direction through it (the projection of its
    unit vector on the null space) is reported. ``candidates`` (default all) are the parameters
    that may be declared so (for the probe the errors, never the marker: it must be fitted).

    Returns
    -------
    Identifiability
    """
    J = np.asarray(jacobian, float).reshape(-1, len(names))
    scale = np.asarray(scale, float)
    Js = J * scale
    candidates = names if candidates is None else candidates
    top = np.linalg.svd(Js, compute_uv=False)[0]
    kept = list(range(len(names)))
    not_identifiable = []
    while True:
        _, s, vt = np.linalg.svd(Js[:, kept], full_matrices=True)
        s_full = np.zeros(len(kept))
        s_full[:s.size] = s
        null = vt[s_full < rtol * top]
        if null.shape[0] == 0:
            break
        proj = np.linalg.norm(null, axis=0)  # each kept parameter's component in the null space
        allowed = [j for j, k in enumerate(kept) if names[k] in candidates]
        if not allowed:
            break
        j = max(allowed, key=lambda jj: proj[jj])
        if proj[j] < 0.1:
            break
        direction = null.T @ null[:, j]
        direction /= np.linalg.norm(direction)
        direction *= np.sign(direction[j])
        sv = float(np.linalg.norm(Js[:, kept] @ direction) / top)
        combo = {names[k]: float(w) for k, w in zip(kept, direction)}
        not_identifiable.append({
            "parameter": names[kept[j]], "singular_value": sv, "combination": combo,
            "trades_with": [n for n, w in combo.items() if n != names[kept[j]] and abs(w) >= 0.01]})
        kept.pop(j)
    ident = tuple(names[k] for k in kept)
    return Identifiability(tuple(names), observability(J, scale, tuple(names)), ident, not_identifiable,
                           observability(J[:, kept], scale[kept], ident))


def _probe_scale(options: CalibrationOptions) -> np.ndarray:
    return np.concatenate([options.tolerances.probe_sd(), np.full(3, MARKER_SD_MM)])


def probe_identifiability(joints: np.ndarray, *, probe: ProbeGeometry = ProbeGeometry(),
                          marker_mm=DEFAULT_MARKER_MM, errors: np.ndarray | None = None,
                          options: CalibrationOptions = CalibrationOptions()) -> Identifiability:
    """Identifiability of the probe errors and the marker from marker readings at ``joints``.

    Parameters
    ----------
    joints : array_like, shape (M, 2)
        (rotation rad, translation mm) of the poses (a protocol's, or a file's).
    probe : ProbeGeometry
    marker_mm : (3,) array_like
        Marker position in {P}, mm.
    errors : array_like, shape (12,), optional
        Where to linearise (probe errors and marker offsets; default the nominal model).
    options : CalibrationOptions
        Its tolerances scale the columns (the marker's by :data:`MARKER_SD_MM`).
    """
    q = np.asarray(joints, float).reshape(-1, 2)
    data = ProbeData(q, np.zeros((len(q), 3)))
    fit = ProbeFitness(data, probe, marker_mm)
    x = np.zeros(12) if errors is None else np.asarray(errors, float).reshape(12)
    return identifiability(fit.full_jacobian(x), _probe_scale(options), ProbeFitness.names,
                           ProbeErrors.NAMES)


def needle_identifiability(data: NeedleData, *, geometry: RobotGeometry = RobotGeometry(),
                           calibration: Calibration | None = None, errors: np.ndarray | None = None,
                           options: CalibrationOptions = CalibrationOptions()) -> Identifiability:
    """Identifiability of the six needle errors from tip readings at the poses of ``data``."""
    fit = NeedleFitness(data, geometry, calibration)
    x = np.zeros(6) if errors is None else np.asarray(errors, float).reshape(6)
    return identifiability(fit.full_jacobian(x), options.tolerances.needle_sd(), NeedleFitness.names)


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


def _check_method(method: str) -> None:
    if method not in SERIAL_METHODS:
        raise ConfigError(f"unknown method '{method}' for a serial part; expected one of "
                          f"{', '.join(SERIAL_METHODS)}")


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

    Returns
    -------
    SerialCalibrationResult
        ``initial_error_mm`` is that of the nominal probe model with the marker where the data
        put it (what the probe errors cost, not the mounting error);
        ``parameters`` a :class:`~trusbot.params.ProbeErrors`; ``nuisance`` the marker's fitted
        position in {P}; ``held`` the unidentifiable zero offsets (``dalpha``, ``ds`` for marker
        data, found by :func:`identifiability`).
    """
    _check_method(method)
    marker = np.asarray(marker_mm, float).reshape(3)
    if not np.all(np.isfinite(marker)):
        raise ConfigError(f"marker position {marker_mm!r} must be three finite numbers in mm")
    names = ProbeFitness.names
    scale = _probe_scale(options)
    prior = np.concatenate([options.tolerances.probe_sd(), np.full(3, np.inf)])
    # Where the marker is, first: the residuals are linear in it (R·m + o), so least squares of
    # the marker alone (nominal probe) finds it from any nominal guess. The identifiability
    # analysis is made there: at a guess far off (on the axis, m = 0) the axis tilt would look
    # unidentifiable, which it is not for the marker the data were taken with.
    marker = marker + fit_lm(ProbeFitness(data, geometry.probe, marker, free=np.arange(9, 12))).x

    def make(free, fixed):
        return ProbeFitness(data, geometry.probe, marker, free, fixed)
    fit, x_all, before, after = _solve(method, make, names, scale, prior, ProbeErrors.NAMES, options)
    prior_report = np.concatenate([options.tolerances.probe_sd(), np.full(3, MARKER_SD_MM)])
    return _result("probe", method, fit, make(None, None), x_all, names, 9, ProbeErrors, before, after,
                   prior_report, MARKER_NAMES, marker, tracker_sigma_mm=options.tracker_sigma_mm)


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
    geometry : RobotGeometry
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
    """
    _check_method(method)
    if reference not in NEEDLE_REFERENCES:
        raise ConfigError(f"unknown needle reference '{reference}'; expected one of {', '.join(NEEDLE_REFERENCES)}")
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


def _pose_groups(positioner: np.ndarray) -> np.ndarray:
    """Index of each row's positioner pose (rows with the same four joints, to 1e-6 rad)."""
    keys = np.round(np.asarray(positioner, float) / 1e-6).astype(np.int64)
    _, index = np.unique(keys, axis=0, return_inverse=True)
    return index.reshape(-1)


def pose_jackknife_std(data: NeedleData, calibration: Calibration | None = None, method: str = "map", *,
                       geometry: RobotGeometry = RobotGeometry(),
                       options: CalibrationOptions = CalibrationOptions(),
                       reference: str = "positioner") -> dict[str, float] | None:
    """Leave-one-pose-out (jackknife) standard deviations of the needle errors.

    On the positioner model (``reference="positioner"``, the default here) the readings of
    one positioner pose share that pose's error of T1 and T2 (sag, backlash, repeatability the
    positioner model does not hold), so they are not independent, and the model-based ``std``
    understates the uncertainty when such errors are present. Refitting with each pose left
    out in turn gives sd_k = sqrt((K − 1)/K · Σ (x_(i) − x̄)²) over the K poses, which sees them.
    With few poses it is itself uncertain (7 poses: ±30 %). ``reference`` as
    :func:`calibrate_needle` (poses are then the measured guide lines): a check of its ``std``.

    Returns
    -------
    dict of str to float, or None
        None with fewer than four poses.
    """
    on_guide = reference == "guide" or (reference == "auto" and data.has_guide)
    groups = guide_pose_groups(data) if on_guide else _pose_groups(data.positioner)
    k = int(groups.max()) + 1 if groups.size else 0
    if k < 4:
        return None
    xs = []
    for g in range(k):
        sub = data.subset(groups != g)
        if on_guide:
            xs.append(_calibrate_needle_on_guide(sub, method, options).x)
            continue

        def make(free, fixed, sub=sub):
            return NeedleFitness(sub, geometry, calibration, free, fixed)
        sd = options.tolerances.needle_sd()
        fit, x_all, _, _ = _solve(method, make, NeedleFitness.names, sd, sd, NeedleFitness.names, options)
        xs.append(x_all)
    X = np.array(xs)
    std = np.sqrt((k - 1) / k * np.sum((X - X.mean(axis=0)) ** 2, axis=0))
    return {n: float(v) for n, v in zip(NeedleErrors.NAMES, std)}
