"""Informative values (§3.2.3, Appendix A) and why they are not identifiability.

The informative value of a parameter is the constant term of the partial
derivative of f* at zero errors — the column of the error Jacobian at zero —
whose x and y components are functions of (θ1, Δ). Table 1 is the largest
absolute component over θ1 ∈ (−180°, 180°), Δ ∈ (30°, 50°), here sampled on the
open intervals in 0.5° steps. The InfoPSO groups are parameters of the same
order of magnitude (the nearest power of ten of the maximum).

Two further views show what the raw values hide: the values scaled by each
parameter's manufacturing tolerance (the position change a typical error makes),
and the collinearity index γ_k = sqrt([(S̃ᵀS̃)⁻¹]_kk) of the unit-normalised
sensitivity columns (γ = 1: independent; γ ≫ 1: that parameter's effect is nearly
a combination of the others').
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..kinematics.stage_fk import stage_jacobian_errors
from ..paper import TABLE1
from ..params import StageErrors, StageGeometry
from ..tolerances import ManufacturingTolerances

__all__ = ["InformativeValues", "informative_values", "groups_by_magnitude", "collinearity_index",
           "PAPER_TABLE1"]

#: Table 1 of the paper, for comparison.
PAPER_TABLE1 = TABLE1


@dataclass(frozen=True)
class InformativeValues:
    """Informative values on a (θ1, Δ) grid.

    Attributes
    ----------
    names : tuple of str
        ``StageErrors.NAMES``, the order of the last axis of ``components``.
    theta1_rad, delta_rad : ndarray, shape (n1,), (n2,)
        Grid axes.
    components : ndarray, shape (n1, n2, 2, 7)
        ∂f*/∂x at zero errors (x and y components).
    maximum : dict of str to float
        Largest absolute component per parameter (Table 1).
    groups : list of tuple of str
        Parameters grouped by order of magnitude, largest first (InfoPSO's order).
    tolerance_scaled : dict of str to float
        Maximum × tolerance: the largest position change of a 1-σ error, mm.
    collinearity : dict of str to float
        γ_k over the grid.
    """

    names: tuple[str, ...]
    theta1_rad: np.ndarray
    delta_rad: np.ndarray
    components: np.ndarray
    maximum: dict
    groups: list
    tolerance_scaled: dict
    collinearity: dict

    def to_dict(self) -> dict:
        """JSON form (what ``trusbot informative --json`` prints).

        Returns
        -------
        dict
            ``max_informative`` (Table 1: mm/rad for δθ, mm/mm for the rest), ``groups``,
            ``tolerance_scaled_mm``, ``collinearity_index`` and the paper's ``paper_table1``;
            the grid and its components are left out.
        """
        return {"max_informative": self.maximum, "groups": [list(g) for g in self.groups],
                "tolerance_scaled_mm": self.tolerance_scaled, "collinearity_index": self.collinearity,
                "paper_table1": PAPER_TABLE1}


def groups_by_magnitude(values: dict[str, float]) -> list[tuple[str, ...]]:
    """Group parameters whose values share the nearest power of ten, largest first.

    Parameters
    ----------
    values : dict of str to float
        Value per parameter (the informative values' maxima); a value ≤ 0 goes last.

    Returns
    -------
    list of tuple of str
        Groups by round(log10(value)), descending; within a group by value, descending.

    Examples
    --------
    >>> groups_by_magnitude({"a": 270.0, "b": 9.1, "c": 4.9, "d": 1.6, "e": 1.0})
    [('a',), ('b', 'c'), ('d', 'e')]
    """
    order = {k: int(round(math.log10(v))) if v > 0 else -99 for k, v in values.items()}
    ranked = sorted(values, key=lambda k: (-order[k], -values[k]))
    groups: list[list[str]] = []
    for k in ranked:
        if groups and order[groups[-1][0]] == order[k]:
            groups[-1].append(k)
        else:
            groups.append([k])
    return [tuple(g) for g in groups]


def collinearity_index(sensitivity: np.ndarray) -> np.ndarray:
    """γ_k of the columns of ``sensitivity`` (n, p), each normalised to unit length.

    Parameters
    ----------
    sensitivity : array_like, shape (n, p)
        Sensitivity columns (any units: each is normalised); a zero column gives NaN.

    Returns
    -------
    ndarray, shape (p,)
        γ_k = sqrt([(S̃ᵀS̃)⁺]_kk), dimensionless, ≥ 1 for independent columns of full rank.
    """
    S = np.asarray(sensitivity, float)
    S = S / np.linalg.norm(S, axis=0)
    return np.sqrt(np.diag(np.linalg.pinv(S.T @ S)))


def informative_values(geometry: StageGeometry = StageGeometry(), *, step_deg: float = 0.5,
                       delta_range_deg: tuple[float, float] = (30.0, 50.0),
                       tolerances: ManufacturingTolerances = ManufacturingTolerances()
                       ) -> InformativeValues:
    """Compute the informative values of the seven stage parameters.

    Parameters
    ----------
    geometry : StageGeometry
        The designed r, d1, d2 (mm) where the derivatives are taken (zero errors).
    step_deg : float
        Sampling step of θ1 and Δ; the open intervals' end points are left out.
    delta_range_deg : (float, float)
        The Δ domain (the paper's (30°, 50°)).
    tolerances : ManufacturingTolerances
        The tolerance of each parameter, for ``tolerance_scaled``.

    Returns
    -------
    InformativeValues
        On the grid θ1 ∈ (−180°, 180°), Δ in the open ``delta_range_deg``; ``maximum``
        mm/rad for δθ1, δθ2 and mm/mm for the others.

    Examples
    --------
    >>> iv = informative_values()
    >>> round(iv.maximum["dtheta1"], 1), round(iv.maximum["dd1"], 2), iv.groups[0]
    (269.8, 9.1, ('dtheta1', 'dtheta2'))
    """
    theta1 = np.radians(np.arange(-180.0 + step_deg, 180.0 - 1e-9, step_deg))
    delta = np.radians(np.arange(delta_range_deg[0] + step_deg, delta_range_deg[1] - 1e-9, step_deg))
    t1, dl = np.meshgrid(theta1, delta, indexing="ij")
    J = stage_jacobian_errors(np.stack([t1, t1 + dl], axis=-1), geometry)
    names = StageErrors.NAMES
    maximum = {n: float(np.max(np.abs(J[..., i]))) for i, n in enumerate(names)}
    tol = tolerances.stage_sd()
    scaled = {n: float(maximum[n] * tol[i]) for i, n in enumerate(names)}
    gamma = collinearity_index(J.reshape(-1, 7))
    return InformativeValues(names=names, theta1_rad=theta1, delta_rad=delta, components=J,
                             maximum=maximum, groups=groups_by_magnitude(maximum),
                             tolerance_scaled=scaled,
                             collinearity={n: float(g) for n, g in zip(names, gamma)})
