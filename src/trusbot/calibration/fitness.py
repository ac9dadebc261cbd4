"""The fitness functions of the paper, vectorised over a whole swarm.

- :class:`StageFitness`, eq. (7): ε = (1/M) Σ |P_i − f*(θ_i; x)|², x the seven errors.
- :class:`AssemblyFitness`, eq. (8): ε = (1/N)(α1 Σ |tip_i − tip*_i|² + α2 Σ |ins_i − T2*_i|²),
  x the six assembly offsets, the stage errors fixed.

Both take ``X`` of shape (P, D) and return (P,); "average error" is sqrt(ε).
An impossible geometry gives NaN, which they return as +inf (the worst).
"""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError, TrusbotError
from ..io.measurements import AssemblyData, StageData
from ..kinematics.assembly import needle_axis, stage_end_points
from ..kinematics.stage_fk import stage_fk
from ..params import Calibration, RobotGeometry, StageGeometry
from .stage_fitness_kernel import (compiled_kernel, pose_trig, stage_fitness, stage_residual_jacobian,
                                   stage_residuals)

__all__ = ["StageFitness", "AssemblyFitness", "average_error_mm"]


def average_error_mm(fitness_value: float) -> float:
    """The paper's "average error": the square root of the fitness, mm.

    Parameters
    ----------
    fitness_value : float
        ε of eq. (7) or (8), mm².

    Returns
    -------
    float
        sqrt(ε), mm (NaN for a negative ε; ``inf`` for an undefined model's ``inf``).
    """
    return float(np.sqrt(fitness_value))


class _Fitness:
    """Mean over poses of the squared residual norm; +inf where the model is undefined.

    Subclasses give ``residuals(x)`` of shape (..., N, k) and ``jacobian(x)``.
    """

    n_params: int

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Residuals of parameters ``x`` (..., n_params): shape (..., N, k), mm."""
        raise NotImplementedError(f"{type(self).__name__} defines no residuals")

    def __call__(self, X: np.ndarray) -> np.ndarray:
        r = self.residuals(X)
        value = np.mean(np.sum(r * r, axis=-1), axis=-1)
        return np.where(np.isfinite(value), value, np.inf)


class StageFitness(_Fitness):
    """Eq. (7) for one stage's measurements.

    Parameters
    ----------
    data : StageData
        M commanded joints (θ1, θ2) in rad and the tracked stage ends (x, y) in mm, stage frame.
    geometry : StageGeometry
        The designed r, d1, d2 (mm) the errors are added to.
    """

    n_params = 7

    def __init__(self, data: StageData, geometry: StageGeometry = StageGeometry()) -> None:
        self.joints = np.asarray(data.joints, float)
        self.measured = np.asarray(data.xy_mm, float)
        self.geometry = geometry
        self.poses = pose_trig(self.joints, self.measured, geometry)
        compiled_kernel()  # load numba's cached code now, not inside a solver's timing

    def __len__(self) -> int:
        return self.joints.shape[0]

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """ε of eq. (7) for particles X (P, 7), shape (P,); +inf where undefined.

        Computed by angle addition (trigonometry once per pose and once per particle,
        :mod:`~trusbot.calibration.stage_fitness_kernel`); other shapes of X go
        through :meth:`residuals`.
        """
        X = np.asarray(X, float)
        if X.ndim == 2 and X.shape[1] == 7:
            return stage_fitness(X, self.poses)
        return super().__call__(X)

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Model minus measurement, shape (..., M, 2), for errors ``x`` (..., 7).

        Parameters
        ----------
        x : array_like, shape (..., 7)
            Stage errors, ``StageErrors.NAMES`` order (rad, mm).

        Returns
        -------
        ndarray, shape (..., M, 2), mm
            f*(θ_i; x) − P_i per pose (eq. 3 minus the measurement); NaN where the geometry
            of x is impossible.
        """
        x = np.asarray(x, float)
        if x.shape == (7,):  # one vector (least squares): angle addition on the poses' trig
            return stage_residuals(x, self.poses)
        return stage_fk(self.joints, self.geometry, x[..., None, :]) - self.measured

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """∂residuals/∂x, shape (M, 2, 7) (the columns of ``stage_jacobian_errors``).

        Parameters
        ----------
        x : array_like, 7 values
            One error vector, ``StageErrors.NAMES`` order (rad, mm): the derivative is taken there.

        Returns
        -------
        ndarray, shape (M, 2, 7)
            mm/rad for δθ1, δθ2, mm/mm for the rest.
        """
        return stage_residual_jacobian(np.asarray(x, float).reshape(7), self.poses)


class AssemblyFitness(_Fitness):
    """Eq. (8) for assembly measurements with the stage errors fixed.

    Parameters
    ----------
    data : AssemblyData
        N positioner joints (θt1, θt2, θb1, θb2) in rad, the tracked T2 (``ins_mm``) and the
        tracked point at the tip distance (``tip_mm``), base frame, mm.
    geometry : RobotGeometry
        The designed geometry; ``needle.tip_distance_mm`` is l of eq. (4).
    stages : Calibration
        Provides the two stages' errors (its assembly part is ignored).
    alpha1 : float
        Weight of the tip point; α2 = 1 − α1 weighs the insertion point T2.
    """

    n_params = 6

    def __init__(self, data: AssemblyData, geometry: RobotGeometry = RobotGeometry(),
                 stages: Calibration | None = None, alpha1: float = 0.5) -> None:
        if not 0.0 <= alpha1 <= 1.0:
            raise ConfigError(f"alpha1 = {alpha1} must lie in [0, 1] (alpha2 = 1 - alpha1)")
        self.data = data
        self.geometry = geometry
        self.stages = stages or Calibration()
        self.alpha1, self.alpha2 = alpha1, 1.0 - alpha1
        self.tip_distance_mm = geometry.needle.tip_distance_mm
        # the stage parts do not depend on the offsets: compute them once
        self._t1, self._t2 = stage_end_points(data.joints, geometry, self.stages, assembly=np.zeros(6))
        with np.errstate(all="ignore"):
            undefined = ~np.all(np.isfinite(self.residuals(np.zeros(6))), axis=-1)
        if undefined.any():
            raise TrusbotError(
                f"the stage calibration is not defined at {int(undefined.sum())} of {len(undefined)} "
                "assembly poses (its lengths make r·sin(Δ/2) > d1 there, an impossible geometry, or "
                "overflow): "
                "recalibrate the stages, e.g. with map or infopso")

    def __len__(self) -> int:
        return self.data.joints.shape[0]

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """ε of eq. (8) for particles X (P, 6), shape (P,); +inf where undefined.

        (1/N) Σ_i (α1 |tip_i − tip*_i|² + α2 |T2_i − ins*_i|²) summed per component
        over (P, N) arrays, without building the weighted residual vector; other shapes
        of X go through :meth:`residuals`.
        """
        X = np.asarray(X, float)
        if X.ndim != 2 or X.shape[1] != 6:
            return super().__call__(X)
        t2 = self._t2 + X[:, None, 3:6]
        d = t2 - (self._t1 + X[:, None, 0:3])
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = self.tip_distance_mm / np.sqrt(np.einsum("pnk,pnk->pn", d, d))
            tip = t2 + d * scale[..., None]
            tip -= self.data.tip_mm
            t2 -= self.data.ins_mm
            value = (self.alpha1 * np.einsum("pnk,pnk->p", tip, tip)
                     + self.alpha2 * np.einsum("pnk,pnk->p", t2, t2)) / d.shape[1]
        return np.where(np.isfinite(value), value, np.inf)

    def model(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Model (tip, T2) for offsets ``x`` (..., 6): each (..., N, 3).

        Parameters
        ----------
        x : array_like, shape (..., 6)
            Assembly offsets, ``AssemblyErrors.NAMES`` order (δx_t … δz_b), mm.

        Returns
        -------
        tip, t2 : ndarray, shape (..., N, 3), mm
            P_Tf* and P_T2* of eq. (4) at every pose, base frame.
        """
        x = np.asarray(x, float)[..., None, :]
        t1 = self._t1 + x[..., 0:3]
        t2 = self._t2 + x[..., 3:6]
        return t2 + needle_axis(t1, t2) * self.tip_distance_mm, t2

    @property
    def residual_weights(self) -> np.ndarray:
        """The design weight of each residual component (eq. 8's √α1 on the tip, √α2 on T2).

        Returns
        -------
        ndarray, shape (6,)
            (√α1,)·3 + (√α2,)·3, dimensionless: the factors :meth:`residuals` applies.
        """
        return np.repeat([np.sqrt(self.alpha1), np.sqrt(self.alpha2)], 3)

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Weighted residuals sqrt(α)·(model − measured), shape (..., N, 6).

        Parameters
        ----------
        x : array_like, shape (..., 6)
            Assembly offsets, mm.

        Returns
        -------
        ndarray, shape (..., N, 6), mm
            sqrt(α1)·(tip* − tip) in columns 0–2, sqrt(α2)·(T2* − ins) in 3–5, so that the
            mean over poses of the squared row norm is ε of eq. (8).
        """
        tip, t2 = self.model(x)
        return np.concatenate([np.sqrt(self.alpha1) * (tip - self.data.tip_mm),
                               np.sqrt(self.alpha2) * (t2 - self.data.ins_mm)], axis=-1)

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """∂residuals/∂x, shape (N, 6, 6), analytic.

        With d = T2 − T1, u = d/|d| and P = (I − u uᵀ)/|d|:
        ∂tip/∂T1 = −l P, ∂tip/∂T2 = I + l P, ∂T2/∂T2 = I.

        Parameters
        ----------
        x : array_like, shape (6,)
            One offset vector, mm: the derivative is taken there.

        Returns
        -------
        ndarray, shape (N, 6, 6)
            Rows the six weighted residual components, columns the six offsets;
            dimensionless (mm/mm).
        """
        x = np.asarray(x, float)
        t1 = self._t1 + x[0:3]
        t2 = self._t2 + x[3:6]
        d = t2 - t1
        n = np.linalg.norm(d, axis=-1)[:, None, None]
        u = d / n[..., 0]
        P = (np.eye(3) - u[:, :, None] * u[:, None, :]) / n
        lP = self.tip_distance_mm * P
        J = np.zeros((len(self), 6, 6))
        J[:, 0:3, 0:3] = -lP
        J[:, 0:3, 3:6] = np.eye(3) + lP
        J[:, 3:6, 3:6] = np.eye(3)
        J[:, 0:3] *= np.sqrt(self.alpha1)
        J[:, 3:6] *= np.sqrt(self.alpha2)
        return J
