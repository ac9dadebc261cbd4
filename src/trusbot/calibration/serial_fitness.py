"""The residuals of the serial parts' error models: probe manipulator and needle driver.

The models are those of :class:`~trusbot.params.ProbeErrors` (9 parameters) and
:class:`~trusbot.params.NeedleErrors` (6), fitted by :mod:`.serial`. Residuals are model minus
tracker reading, mm:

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

Each class gives ``residuals`` (..., N, 3) over a swarm of parameter vectors, its analytic
``jacobian`` (:mod:`trusbot.kinematics.probe`, :mod:`trusbot.kinematics.needle`), and
``__call__``, the mean squared residual norm (mm², as eq. 7).
"""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError, TrusbotError
from ..io.measurements import NeedleData, ProbeData
from ..kinematics.assembly import stage_end_points
from ..kinematics.needle import needle_tip, needle_tip_axis_jacobian, needle_tip_jacobian
from ..kinematics.probe import probe_frame, probe_point, probe_point_jacobian
from ..params import Calibration, NeedleErrors, ProbeErrors, ProbeGeometry, RobotGeometry
from ..protocols import DEFAULT_MARKER_MM

__all__ = ["MARKER_NAMES", "ProbeFitness", "NeedleFitness", "GuideNeedleFitness", "guide_pose_groups"]

#: The marker's coordinates in {P}, the probe calibration's nuisance parameters (mm).
MARKER_NAMES = ("marker_x_mm", "marker_y_mm", "marker_z_mm")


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
        """The full parameter vector(s) (..., P_all) of free values ``x`` (..., n_params).

        Parameters
        ----------
        x : array_like, shape (..., n_params)
            The free parameters, in ``free``'s order and the parameters' units.

        Returns
        -------
        ndarray, shape (..., P_all)
            ``fixed`` with the free entries replaced by ``x`` (a new array).
        """
        x = np.asarray(x, float)
        out = np.broadcast_to(self.fixed, x.shape[:-1] + self.fixed.shape).copy()
        out[..., self.free] = x
        return out

    def full_residuals(self, X: np.ndarray) -> np.ndarray:
        """Model minus measurement for full parameter vectors.

        Parameters
        ----------
        X : array_like, shape (..., P_all)
            Every parameter, free or not, in ``names`` order (then the nuisance parameters).

        Returns
        -------
        ndarray, shape (..., rows, 3), mm
            One row per reading (the subclass says which rows).
        """
        raise NotImplementedError(f"{type(self).__name__} defines no residuals")

    def full_jacobian(self, X: np.ndarray) -> np.ndarray:
        """∂full_residuals/∂X at one full parameter vector.

        Parameters
        ----------
        X : array_like, P_all values
            Where the derivative is taken.

        Returns
        -------
        ndarray, shape (rows, 3, P_all)
            mm per the parameter's unit.
        """
        raise NotImplementedError(f"{type(self).__name__} defines no Jacobian")

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Model minus measurement, shape (..., N, 3), mm, for free parameters ``x`` (..., n_params).

        Parameters
        ----------
        x : array_like, shape (..., n_params)
            The free parameters (the others at ``fixed``).

        Returns
        -------
        ndarray, shape (..., rows, 3), mm
            :meth:`full_residuals` of :meth:`full` (x); rows = N readings (N + 2K for
            :class:`GuideNeedleFitness`).
        """
        return self.full_residuals(self.full(x))

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """∂residuals/∂x, shape (N, 3, n_params), analytic.

        Parameters
        ----------
        x : array_like, n_params values
            The free parameters where the derivative is taken.

        Returns
        -------
        ndarray, shape (rows, 3, n_params)
            The free columns of :meth:`full_jacobian`, mm per the parameter's unit.
        """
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
        N probe joints (α rad, s mm) and the tracked marker positions (N, 3) mm, base frame.
    probe : ProbeGeometry
        The designed probe manipulator (mm, rad).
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
        """The marker's model minus measured position.

        Parameters
        ----------
        X : array_like, shape (..., 12)
            Nine probe errors (rad, mm, 1), then the marker's offset from ``marker_mm`` (mm).

        Returns
        -------
        ndarray, shape (..., N, 3), mm
            probe_point(marker_mm + offset, α_i, s_i; errors) − M_i, base frame.
        """
        X = np.asarray(X, float)[..., None, :]  # (..., 1, 12) against the N poses
        marker = self.marker_mm + X[..., 9:12]
        return probe_point(marker, self.alpha, self.s, probe=self.probe, errors=X[..., 0:9]) - self.measured

    def full_jacobian(self, X: np.ndarray) -> np.ndarray:
        """(N, 3, 12): the probe errors' columns (analytic) and the marker's (the rotation R).

        Parameters
        ----------
        X : array_like, 12 values
            Where the derivative is taken.

        Returns
        -------
        ndarray, shape (N, 3, 12)
            mm/rad, mm/mm, mm per unit scale (``ProbeErrors.UNITS``), then dimensionless (mm/mm)
            for the marker.
        """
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
        N positioner joints (rad), needle joints (φ rad, s mm) and tracked tips (N, 3) mm.
    geometry : RobotGeometry
        The designed geometry the positioner model uses.
    calibration : Calibration, optional
        The calibrated positioner (nominal when omitted).
    free, fixed : as :class:`ProbeFitness` (over the six needle errors).
        Indices of the free parameters among the six, and the values of the others.

    Raises
    ------
    TrusbotError
        The positioner calibration is undefined at a pose.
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
        """The tip's model minus measured position.

        Parameters
        ----------
        X : array_like, shape (..., 6)
            Needle errors, ``NeedleErrors.NAMES`` order (mm, 1, rad, rad, mm, mm).

        Returns
        -------
        ndarray, shape (..., N, 3), mm
            needle_tip(T1_i, T2_i, s_i, φ_i; X) − tip_i, base frame.
        """
        X = np.asarray(X, float)[..., None, :]
        return needle_tip(self.t1, self.t2, self.insertion, self.rotation, X) - self.measured

    def full_jacobian(self, X: np.ndarray) -> np.ndarray:
        """∂full_residuals/∂X, analytic (:func:`~trusbot.kinematics.needle.needle_tip_jacobian`).

        Parameters
        ----------
        X : array_like, 6 values
            Where the derivative is taken.

        Returns
        -------
        ndarray, shape (N, 3, 6)
            mm/mm, mm per unit scale, mm/rad, mm/rad, mm/mm, mm/mm.
        """
        X = np.asarray(X, float).reshape(6)
        return np.broadcast_to(needle_tip_jacobian(self.t1, self.t2, self.insertion, self.rotation, X),
                               (len(self), 3, 6)).copy()


def guide_pose_groups(data: NeedleData) -> np.ndarray:
    """Index (N,) of each row's measured guide line (rows with the same six guide values).

    Parameters
    ----------
    data : NeedleData
        With the guide columns ``ins_mm`` and ``guide_mm`` (N, 3), mm.

    Returns
    -------
    ndarray of int, shape (N,)
        0 … K − 1, numbered in the sorted order of the (ins, guide) values (exactly equal
        values: no tolerance).

    Raises
    ------
    ConfigError
        The data have no guide columns.
    """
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
        Indices of the free parameters, and the values of the others.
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
        """The tips' model minus readings, then the guide lines' true minus read T2 and G.

        Parameters
        ----------
        X : array_like, shape (..., 6 + 6K)
            Needle errors, then K × 3 offsets of the true T2 and K × 3 of the true G from
            their readings (mm).

        Returns
        -------
        ndarray, shape (..., N + 2K, 3), mm
            Tips (T1 = 2 T2 − G), then T2 − ins, then G − guide, base frame.
        """
        X = np.asarray(X, float)
        t2, g = self._lines(X)
        t2r, gr = t2[..., self.pose, :], g[..., self.pose, :]
        tip = needle_tip(2.0 * t2r - gr, t2r, self.insertion, self.rotation, X[..., None, 0:6]) - self.measured
        return np.concatenate([tip, t2 - self.ins, g - self.guide], axis=-2)

    def full_jacobian(self, X: np.ndarray) -> np.ndarray:
        """(N + 2K, 3, 6 + 6K), analytic: the needle errors' columns and each pose's T2 and G.

        The tip depends on G only through u = (G − T2)/|G − T2|:
        ∂tip/∂G = ∂tip/∂u · (I − u uᵀ)/|G − T2| and ∂tip/∂T2 = I − ∂tip/∂G.

        Parameters
        ----------
        X : array_like, 6 + 6K values
            Where the derivative is taken.

        Returns
        -------
        ndarray, shape (N + 2K, 3, 6 + 6K)
            mm per the parameter's unit (dimensionless for the T2 and G columns).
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

