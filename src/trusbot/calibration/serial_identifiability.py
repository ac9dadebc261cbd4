"""What a serial part's measurements can determine, computed from its tolerance-scaled Jacobian.

Identifiability is computed, not asserted (:func:`identifiability`): the tolerance-scaled
Jacobian's exact null directions name the parameters the data cannot determine. For the
probe these are ``dalpha`` (a rotation zero offset turns the marker about the axis, exactly as
moving the marker by the same angle would) and ``ds`` (a translation zero offset moves the
marker along the translation direction, exactly as the marker's height and the axis offset
would). ``lm`` then fits the identifiable set only and holds the others at 0; ``map`` fits all
with the tolerance priors, and the unidentifiable ones keep their prior (mean 0, posterior sd
= prior sd, reported as computed). The marker's prior is flat: nothing but the data says where
it is.


The observability of a parameter set (condition number, O1) is :mod:`.identifiability`'s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..io.measurements import NeedleData, ProbeData
from ..params import Calibration, ProbeErrors, ProbeGeometry, RobotGeometry
from ..protocols import DEFAULT_MARKER_MM
from .calibrate import CalibrationOptions
from .identifiability import Observability, observability
from .serial_fitness import NeedleFitness, ProbeFitness

__all__ = ["MARKER_SD_MM", "NULL_RTOL", "Identifiability", "identifiability", "probe_scale",
           "probe_identifiability", "needle_identifiability"]

#: How well the marker's mounting is known, mm (1 σ per axis): the scale of its columns in the
#: identifiability analysis (MAP gives it no prior).
MARKER_SD_MM = 5.0
#: A singular value of the tolerance-scaled Jacobian below this fraction of the largest is a
#: null direction (the data cannot see it at all; rounding leaves ~1e-15).
NULL_RTOL = 1e-8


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
        """JSON form.

        Returns
        -------
        dict
            ``identifiable`` (names), ``not_identifiable`` (as the attribute), and the two
            observabilities as ``all_parameters`` and ``identifiable_set``.
        """
        return {"identifiable": list(self.identifiable), "not_identifiable": self.not_identifiable,
                "all_parameters": self.observability.to_dict(),
                "identifiable_set": self.fitted_observability.to_dict()}

    def warning(self) -> str | None:
        """A sentence naming the parameters these data cannot determine, or None.

        Returns
        -------
        str or None
            Each parameter not identifiable, what it trades with and its null singular value
            (relative to the largest); None when every candidate is identifiable.
        """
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

    Parameters
    ----------
    jacobian : array_like, shape (N, k, p) or (n, p)
        ∂residuals/∂parameters (leading axes flattened into rows), mm per the parameter's unit.
    scale : array_like, shape (p,)
        The parameters' tolerances, in their units.
    names : tuple of str
        The p parameter names, in the Jacobian's column order.
    candidates : tuple of str, optional
        The parameters that may be declared not identifiable (default all).
    rtol : float
        A singular value below ``rtol`` × the largest is a null direction.

    Returns
    -------
    Identifiability
        Parameters are removed one at a time (the one with the largest null-space component,
        at least 0.1) until no null direction is left or none of the rest may be removed.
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


def probe_scale(options: CalibrationOptions) -> np.ndarray:
    """The columns' scale of the probe's 12 parameters: the nine errors' tolerances, then the marker's.

    Parameters
    ----------
    options : CalibrationOptions
        Its ``tolerances.probe_sd()`` (rad, mm, 1) scale the nine probe errors.

    Returns
    -------
    ndarray, shape (12,)
        The nine probe errors' sd, then :data:`MARKER_SD_MM` (mm) for each of the marker's
        three coordinates.
    """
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
        The designed probe manipulator (mm, rad).
    marker_mm : (3,) array_like
        Marker position in {P}, mm.
    errors : array_like, shape (12,), optional
        Where to linearise (probe errors and marker offsets; default the nominal model).
    options : CalibrationOptions
        Its tolerances scale the columns (the marker's by :data:`MARKER_SD_MM`).

    Returns
    -------
    Identifiability
        Over the 12 parameters (``ProbeFitness.names``); only the nine probe errors may be
        declared not identifiable (``dalpha`` and ``ds`` at the nominal model).
    """
    q = np.asarray(joints, float).reshape(-1, 2)
    data = ProbeData(q, np.zeros((len(q), 3)))
    fit = ProbeFitness(data, probe, marker_mm)
    x = np.zeros(12) if errors is None else np.asarray(errors, float).reshape(12)
    return identifiability(fit.full_jacobian(x), probe_scale(options), ProbeFitness.names,
                           ProbeErrors.NAMES)


def needle_identifiability(data: NeedleData, *, geometry: RobotGeometry = RobotGeometry(),
                           calibration: Calibration | None = None, errors: np.ndarray | None = None,
                           options: CalibrationOptions = CalibrationOptions()) -> Identifiability:
    """Identifiability of the six needle errors from tip readings at the poses of ``data``.

    Parameters
    ----------
    data : NeedleData
        The poses (positioner and needle joints); the readings themselves are not used.
    geometry : RobotGeometry
        The designed geometry of the positioner model.
    calibration : Calibration, optional
        The calibrated positioner (nominal when omitted).
    errors : array_like, shape (6,), optional
        Needle errors where to linearise (default zero).
    options : CalibrationOptions
        Its ``tolerances.needle_sd()`` scale the columns.

    Returns
    -------
    Identifiability
        Over the six ``NeedleErrors.NAMES`` (the positioner-model Jacobian, whether or not
        ``data`` has guide columns).
    """
    fit = NeedleFitness(data, geometry, calibration)
    x = np.zeros(6) if errors is None else np.asarray(errors, float).reshape(6)
    return identifiability(fit.full_jacobian(x), options.tolerances.needle_sd(), NeedleFitness.names)
