"""Identifiability of a calibration: covariance, correlations, observability.

For residuals r(x) with Jacobian J (rows: measurements, columns: parameters):

- σ̂² = SSR / (n − p) estimates the residual variance (n residual components,
  p parameters); the covariance of x̂ is σ̂² (JᵀJ)⁻¹, or (J_wᵀ J_w)⁻¹ for MAP, whose
  J_w carries the data weights and the prior rows;
- the *scaled* Jacobian J·diag(s), s the parameters' tolerances, makes columns
  comparable: its singular values σ_1 ≥ … ≥ σ_p, condition number σ_1/σ_p and the
  observability index O1 = (σ_1 ⋯ σ_p)^(1/p) / √n (Borm & Menq 1991) say how well
  the poses determine the parameters, before any fitting (the unscaled condition
  number, in mixed rad/mm units, is reported too: ~2·10⁵ for the 288-pose protocol);
- the right singular vectors of the smallest singular values name the parameter
  combinations the data cannot see.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Observability", "observability", "covariance_report", "CovarianceReport"]


@dataclass(frozen=True)
class Observability:
    """Observability of a parameter set for a set of poses.

    Attributes
    ----------
    names : tuple of str
        The parameters, in the Jacobian's column order.
    singular_values : ndarray, shape (p,)
        Of the tolerance-scaled Jacobian, descending.
    condition_number : float
        σ_1/σ_p of the scaled Jacobian (inf when σ_p = 0).
    o1 : float
        Borm & Menq's O1 index (larger is better).
    weak_combinations : list of dict
        For each singular value below ``weak_ratio`` × the largest: the value and the
        combination ``{name: weight}`` (a unit vector in scaled units).
    condition_number_unscaled : float
        σ_1/σ_p of the Jacobian as given (mixed units).
    """

    names: tuple[str, ...]
    singular_values: np.ndarray
    condition_number: float
    o1: float
    weak_combinations: list
    condition_number_unscaled: float = float("nan")

    def to_dict(self) -> dict:
        """JSON form.

        Returns
        -------
        dict
            ``singular_values`` (list), both condition numbers, ``o1``, ``weak_combinations``;
            ``names`` is left out.
        """
        return {"singular_values": self.singular_values.tolist(),
                "condition_number": self.condition_number,
                "condition_number_unscaled": self.condition_number_unscaled, "o1": self.o1,
                "weak_combinations": self.weak_combinations}

    def describe(self, what: str = "these poses") -> str:
        """One line: the singular values, condition numbers and O1 (what ``calibrate`` prints).

        Parameters
        ----------
        what : str
            What the poses are called in the line.

        Returns
        -------
        str
            The line, numbers to 3 significant digits.
        """
        sv = ", ".join(f"{v:.3g}" for v in self.singular_values)
        return (f"observability of {what} (tolerance-scaled Jacobian, dimensionless): singular values "
                f"[{sv}], condition number {self.condition_number:.3g} "
                f"(unscaled {self.condition_number_unscaled:.3g}), O1 {self.o1:.3g}")

    def warning(self) -> str | None:
        """A sentence naming the poorly identified combinations, or None.

        Returns
        -------
        str or None
            Each weak combination with its terms of weight ≥ 0.1 and its singular value;
            None when there is none.
        """
        if not self.weak_combinations:
            return None
        parts = []
        for w in self.weak_combinations:
            terms = " ".join(f"{v:+.2f}·{k}" for k, v in w["combination"].items() if abs(v) >= 0.1)
            parts.append(f"[{terms}] (σ = {w['singular_value']:.3g})")
        return ("poorly identified (the data barely see these combinations of tolerance-scaled "
                f"parameters; condition number {self.condition_number:.3g}): " + "; ".join(parts))


def observability(jacobian: np.ndarray, scale: np.ndarray, names: tuple[str, ...], *,
                  weak_ratio: float = 1e-3) -> Observability:
    """Observability of the parameters from a Jacobian (n, p) and tolerances (p,).

    Parameters
    ----------
    jacobian : array_like, shape (n, p) or (..., p)
        ∂residuals/∂parameters; leading axes are flattened into n rows (a stage's (M, 2, 7)
        is 2M rows). Units: the residuals' per the parameters'.
    scale : array_like, shape (p,)
        The parameters' tolerances, in their units: the columns are multiplied by them.
    names : tuple of str
        The p parameter names.
    weak_ratio : float
        A singular value below ``weak_ratio`` × the largest is a weak combination.

    Returns
    -------
    Observability
        Of the scaled Jacobian; O1 divides by √n with n the number of rows (residual
        components, not poses). Each weak combination's sign makes its largest weight positive.
    """
    raw = np.asarray(jacobian, float).reshape(-1, len(names))
    raw_s = np.linalg.svd(raw, compute_uv=False)
    J = raw * np.asarray(scale, float)
    _, s, vt = np.linalg.svd(J, full_matrices=False)
    with np.errstate(divide="ignore"):
        cond = float(s[0] / s[-1]) if s[-1] > 0 else float("inf")
    o1 = float(np.exp(np.mean(np.log(np.maximum(s, 1e-300)))) / np.sqrt(J.shape[0]))
    weak = []
    for value, vec in zip(s, vt):
        if value < weak_ratio * s[0]:
            vec = vec * np.sign(vec[np.argmax(np.abs(vec))])
            weak.append({"singular_value": float(value),
                         "combination": {n: float(c) for n, c in zip(names, vec)}})
    cond_raw = float(raw_s[0] / raw_s[-1]) if raw_s[-1] > 0 else float("inf")
    return Observability(names, s, cond, o1, weak, cond_raw)


@dataclass(frozen=True)
class CovarianceReport:
    """Standard deviations and correlations of identified parameters.

    Attributes
    ----------
    std : dict of str to float
        Standard deviation per parameter, in its unit (rad or mm).
    correlation : list of list of float, shape (p, p)
        Correlation matrix, in the order of ``std`` (0 where a deviation is 0).
    """

    std: dict[str, float]
    correlation: list[list[float]]

    def to_dict(self) -> dict:
        """JSON form.

        Returns
        -------
        dict
            ``std`` (name: sd in the parameter's unit) and ``correlation`` (nested lists).
        """
        return {"std": dict(self.std), "correlation": [list(r) for r in self.correlation]}


def covariance_report(cov: np.ndarray, names: tuple[str, ...]) -> CovarianceReport:
    """Standard deviations and the correlation matrix of a covariance (p, p).

    Parameters
    ----------
    cov : array_like, shape (p, p)
        A parameter covariance, in the parameters' units squared.
    names : tuple of str
        The p parameter names, in its order.

    Returns
    -------
    CovarianceReport
        sd = sqrt(diag) (negative diagonal entries count as 0); correlations cov_ij/(sd_i sd_j),
        0 where a sd is 0.

    Examples
    --------
    >>> rep = covariance_report(np.array([[4.0, 1.0], [1.0, 1.0]]), ("a", "b"))
    >>> rep.std, rep.correlation[0][1]
    ({'a': 2.0, 'b': 1.0}, 0.5)
    """
    cov = np.asarray(cov, float)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    return CovarianceReport(std={n: float(v) for n, v in zip(names, sd)},
                            correlation=np.nan_to_num(corr).tolist())
