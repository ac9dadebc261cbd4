"""The needle in tissue: a bevel tip that bends, and a gland that the needle pushes.

**Bevel-tip needle (Webster et al. 2006).** R. J. Webster III, J. S. Kim, N. J. Cowan,
G. S. Chirikjian, A. M. Okamura, "Nonholonomic modeling of needle steering", Int. J.
Robotics Research 25(5–6):509–525, 2006. The tip frame (R, p) moves with the body
velocity (v·e3, κ·v·e1 + ω·e3): inserting at speed v carries the tip along its axis
while the axis turns at κ·v towards the bevel's side; spinning the needle (ω, here the
needle driver's ``needle_rotation_rad``) turns the bevel about the axis and moves no
point. With the rotation held, the path is a circular arc of radius 1/κ in the plane of
the axis and the bevel direction b:

    p(s) = p0 + t0 · sin(κ s)/κ + b · (1 − cos(κ s))/κ                     (arc)

and an insertion made of steps of constant rotation is a chain of such arcs
(:func:`arc`, :func:`path_points`; the frame (t, b) carried along, without twist, by
:func:`transport`). The bevel direction at rotation φ is b = cos φ · m1 + sin φ · m2,
where (m1, m2) start as :func:`~trusbot.kinematics.needle.needle_frame` of the entry
direction and are carried along the path.

**Ranges (18-G biopsy needles in prostate).** Webster et al. fitted κ for a thin Nitinol
needle in a soft phantom; a stainless 18-G biopsy needle is much stiffer. Measured
deflections of 18-G needles: Halstuch et al., "Assessment of needle tip deflection
during transrectal guided prostate biopsy: implications for targeted biopsies",
J. Endourol. 32(3), 2018 — 568 biopsies in 51 patients, median tip deflection 1.77 mm
(IQR 1.35–2.47 mm); and a bench study of 18-G Bard needles fired into a gelatin of
prostate-like modulus (PubMed 27708117, "Deflection analysis of different needle
designs for prostate biopsy and focal therapy", 2016), 0.9 mm mean (0.3–1.3 mm) over
20–60 mm. A deflection δ after a length L in tissue is δ ≈ κ L²/2, so 1–2 mm over
40–60 mm is a radius 1/κ of about 0.4–1.8 m. :data:`CURVATURE_RANGE_PER_MM` takes
radii 0.5–3 m (κ from 1/3000 to 1/500 per mm): **our estimate from those figures**,
not a fit (kept in :mod:`trusbot.tissue_ranges`, which the closed loop's priors read too).

**Gland motion.** The needle drags the gland along its path as it goes in; we model the
target's displacement along the entry direction as A·(1 − exp(−s/λ)) for an in-tissue
length s (it relaxes as the needle comes out). Seeds placed through needles end up
misplaced most along the needle (a mean of about 3.8 mm along z of 4.9 mm overall,
reported by the University of Alberta brachytherapy group for 1197 seeds); gold markers
move up to 12 mm superior–inferior after HDR needle insertion (Radiat. Oncol. 7:24,
2012). :data:`GLAND_SHIFT_RANGE_MM` = 0.5–4 mm and λ = 15–30 mm are **our estimate**
of "a few millimetres along the needle", not a fit to those data.

The ``ideal`` tissue (:meth:`TissueModel.ideal`) keeps the needle straight and the gland
still. Every function here is pure and broadcasts over leading axes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError
from ..kinematics.needle import needle_direction, needle_frame, needle_tip
from ..randomness import RNGLike, seed_from
from ..tissue_ranges import CURVATURE_RANGE_PER_MM, GLAND_LENGTH_RANGE_MM, GLAND_SHIFT_RANGE_MM
from .robot import VirtualRobot

__all__ = ["CURVATURE_RANGE_PER_MM", "GLAND_SHIFT_RANGE_MM", "GLAND_LENGTH_RANGE_MM", "TissueModel",
           "arc", "transport", "bevel_direction", "path_points", "gland_shift_mm", "NeedleInTissue"]


@dataclass(frozen=True)
class TissueModel:
    """How the tissue bends the needle and moves the target.

    Attributes
    ----------
    curvature_per_mm : float
        κ of the bevel tip's path, 1/mm (0: a straight needle).
    gland_shift_mm : float
        A, the target's largest displacement along the needle's entry direction, mm.
    gland_length_mm : float
        λ, the in-tissue length over which the displacement builds up, mm.
    surface_z_mm : float
        z of the tissue surface (the insertion plane), mm: the needle is straight above it.
    """

    curvature_per_mm: float = 1.0 / 1000.0
    gland_shift_mm: float = 2.0
    gland_length_mm: float = 20.0
    surface_z_mm: float = -140.0

    def __post_init__(self) -> None:
        for name in ("curvature_per_mm", "gland_shift_mm", "gland_length_mm", "surface_z_mm"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"TissueModel.{name} = {getattr(self, name)} must be finite")
        if self.curvature_per_mm < 0 or self.gland_shift_mm < 0 or self.gland_length_mm <= 0:
            raise ConfigError(f"TissueModel needs curvature >= 0 (got {self.curvature_per_mm} 1/mm), "
                              f"gland shift >= 0 (got {self.gland_shift_mm} mm) and length > 0 "
                              f"(got {self.gland_length_mm} mm)")

    @classmethod
    def ideal(cls, surface_z_mm: float = -140.0) -> TissueModel:
        """A straight needle in a gland that does not move."""
        return cls(0.0, 0.0, 20.0, surface_z_mm)

    @classmethod
    def draw(cls, rng: RNGLike = None, surface_z_mm: float = -140.0) -> TissueModel:
        """A tissue drawn from the ranges: κ log-uniform, A and λ uniform."""
        g = np.random.default_rng([seed_from(rng), 24])
        lo, hi = np.log(CURVATURE_RANGE_PER_MM)
        return cls(float(np.exp(g.uniform(lo, hi))), float(g.uniform(*GLAND_SHIFT_RANGE_MM)),
                   float(g.uniform(*GLAND_LENGTH_RANGE_MM)), surface_z_mm)


def _sinc_terms(kappa: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """sin(κs)/κ and (1 − cos(κs))/κ, continuous at κ = 0 (s and κ s²/2 there)."""
    x = kappa * s
    small = np.abs(x) < 1e-6
    safe = np.where(small, 1.0, kappa)
    a = np.where(small, s * (1.0 - x * x / 6.0), np.sin(x) / safe)
    b = np.where(small, s * x / 2.0, (1.0 - np.cos(x)) / safe)
    return a, b


def arc(start_mm, tangent, bevel, curvature_per_mm, length_mm) -> tuple[np.ndarray, np.ndarray]:
    """Points and tangents of a constant-curvature arc (Webster's model, rotation held).

    Parameters
    ----------
    start_mm : array_like, shape (..., 3), mm
    tangent, bevel : array_like, shape (..., 3)
        Unit tangent t0 and unit bevel direction b (perpendicular to t0): the side the
        path bends to.
    curvature_per_mm : array_like, shape (...), 1/mm
    length_mm : array_like, shape (...), mm
        Arc length s from the start.

    Returns
    -------
    points : ndarray, shape (..., 3), mm
        p0 + t0·sin(κs)/κ + b·(1 − cos(κs))/κ.
    tangents : ndarray, shape (..., 3)
        t0·cos(κs) + b·sin(κs).

    >>> p, t = arc([0, 0, 0], [0, 0, -1.0], [1.0, 0, 0], 1 / 1000, 100.0)
    >>> p.round(4).tolist(), t.round(4).tolist()
    ([4.9958, 0.0, -99.8334], [0.0998, 0.0, -0.995])
    """
    k = np.asarray(curvature_per_mm, float)
    s = np.asarray(length_mm, float)
    t0, b = np.asarray(tangent, float), np.asarray(bevel, float)
    sa, sb = _sinc_terms(k, s)
    points = np.asarray(start_mm, float) + t0 * sa[..., None] + b * sb[..., None]
    x = (k * s)[..., None]
    return points, t0 * np.cos(x) + b * np.sin(x)


def transport(tangent, m1, m2, bevel, curvature_per_mm, length_mm) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Carry the tip frame (t, m1, m2) along an arc bending towards ``bevel``, without twist.

    Every vector turns by the angle κ·s about t × b; returns (t, m1, m2), each (..., 3).
    """
    t = np.asarray(tangent, float)
    b = np.asarray(bevel, float)
    angle = (np.asarray(curvature_per_mm, float) * np.asarray(length_mm, float))[..., None]
    c, s = np.cos(angle), np.sin(angle)

    def turn(v: np.ndarray) -> np.ndarray:  # the rotation taking t to t·c + b·s, in the (t, b) plane
        vt, vb = np.sum(v * t, -1, keepdims=True), np.sum(v * b, -1, keepdims=True)
        return v + vt * ((c - 1.0) * t + s * b) + vb * ((c - 1.0) * b - s * t)

    return turn(t), turn(np.asarray(m1, float)), turn(np.asarray(m2, float))


def bevel_direction(m1, m2, rotation_rad) -> np.ndarray:
    """The side the bevel bends to at the needle driver's rotation φ: cos φ·m1 + sin φ·m2 (..., 3)."""
    phi = np.asarray(rotation_rad, float)[..., None]
    return np.cos(phi) * np.asarray(m1, float) + np.sin(phi) * np.asarray(m2, float)


def path_points(start_mm, tangent, segment_lengths_mm, segment_rotations_rad, curvature_per_mm,
                at_mm) -> tuple[np.ndarray, np.ndarray]:
    """Points and tangents of a chain of arcs at arc lengths ``at_mm`` from the start.

    Parameters
    ----------
    start_mm, tangent : array_like, shape (3,)
        Where the path enters the tissue, and its unit direction there.
    segment_lengths_mm, segment_rotations_rad : array_like, shape (K,)
        Each step's length (mm, > 0) and the needle rotation held during it (rad).
    curvature_per_mm : float
    at_mm : array_like, shape (M,)
        Arc lengths, mm; beyond the last segment the path goes on as the last arc.

    Returns
    -------
    points, tangents : ndarray, shape (M, 3)
    """
    at = np.asarray(at_mm, float).reshape(-1)
    lengths = np.asarray(segment_lengths_mm, float).reshape(-1)
    rotations = np.asarray(segment_rotations_rad, float).reshape(-1)
    t = np.asarray(tangent, float).reshape(3)
    t = t / np.linalg.norm(t)
    m1, m2 = needle_frame(t)
    p = np.asarray(start_mm, float).reshape(3)
    points, tangents = np.empty((len(at), 3)), np.empty((len(at), 3))
    begin = 0.0
    todo = np.ones(len(at), bool)
    if len(lengths) == 0:
        lengths, rotations = np.array([np.inf]), np.array([0.0])
    for k, (length, phi) in enumerate(zip(lengths, rotations)):
        last = k == len(lengths) - 1
        b = bevel_direction(m1, m2, phi)
        mask = todo & ((at <= begin + length) | last)
        if mask.any():
            points[mask], tangents[mask] = arc(p, t, b, curvature_per_mm, at[mask] - begin)
        todo &= ~mask
        if last:
            break
        p = arc(p, t, b, curvature_per_mm, length)[0]
        t, m1, m2 = transport(t, m1, m2, b, curvature_per_mm, length)
        begin += length
    return points, tangents


def gland_shift_mm(in_tissue_mm, tissue: TissueModel) -> np.ndarray:
    """The target's displacement along the entry direction, A·(1 − exp(−s/λ)), mm (...)."""
    s = np.maximum(np.asarray(in_tissue_mm, float), 0.0)
    return tissue.gland_shift_mm * -np.expm1(-s / tissue.gland_length_mm)


@dataclass
class NeedleInTissue:
    """The twin's needle in tissue: follows the robot's needle moves and keeps the true path.

    Wraps a :class:`~trusbot.twin.robot.VirtualRobot` as a driver: each needle
    move is recorded as a segment of constant rotation (a move that changes both the
    insertion and the rotation is taken as the rotation first); a retraction takes the tip
    back along its own path; a needle fully out starts a fresh path at the next insertion.

    Attributes
    ----------
    robot : VirtualRobot
    tissue : TissueModel
    target_mm : ndarray, shape (3,)
        The target where it lies before the needle touches the gland, mm (base frame).
    """

    robot: VirtualRobot
    tissue: TissueModel
    target_mm: np.ndarray
    _lengths: list[float] = field(default_factory=list)
    _rotations: list[float] = field(default_factory=list)
    _entry: tuple[np.ndarray, np.ndarray, float] | None = None

    def __post_init__(self) -> None:
        self.target_mm = np.asarray(self.target_mm, float).reshape(3)

    def __getattr__(self, name: str):
        # the driver interface (geometry, homed, home, wait, stop, ...) is the robot's
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.robot, name)

    # ------------------------------------------------------------------ motion
    def _start(self) -> tuple[np.ndarray, np.ndarray, float]:
        """(entry point on the surface, direction, air length from the needle's start to it)."""
        t1, t2 = self.robot.true_end_points()
        q = self.robot.read_joints()
        errors = self.robot.true_calibration.needle
        start = needle_tip(t1, t2, 0.0, q[6], errors)
        d = needle_direction(t2 - t1, errors)
        air = (self.tissue.surface_z_mm - start[2]) / d[2] if abs(d[2]) > 1e-12 else 0.0
        air = max(float(air), 0.0)
        return start + d * air, d, air

    def move_joints(self, target: np.ndarray, *, wait: bool = True) -> float:
        """The robot's move; then the needle's new length in tissue is added or taken back."""
        before = self.robot.read_joints()
        seconds = self.robot.move_joints(target, wait=wait)
        after = self.robot.read_joints()
        if before[7] <= 1e-9 and after[7] > 1e-9:
            self._lengths, self._rotations = [], []
            self._entry = self._start()
        if self._entry is None:
            return seconds
        air = self._entry[2]
        old, new = max(before[7] - air, 0.0), max(after[7] - air, 0.0)
        if new > old:
            self._lengths.append(new - old)
            self._rotations.append(float(after[6]))
        elif new < old:
            self._truncate(new)
        if after[7] <= 1e-9:
            self._entry = None
        return seconds

    def _truncate(self, length: float) -> None:
        total, lengths, rotations = 0.0, [], []
        for ln, phi in zip(self._lengths, self._rotations):
            if total + ln >= length:
                if length - total > 0:
                    lengths.append(length - total)
                    rotations.append(phi)
                break
            lengths.append(ln)
            rotations.append(phi)
            total += ln
        self._lengths, self._rotations = lengths, rotations

    # ------------------------------------------------------------------ the truth
    @property
    def in_tissue_mm(self) -> float:
        """How much needle is in the tissue now, mm."""
        return float(sum(self._lengths))

    def shaft_points(self, spacing_mm: float = 0.25) -> np.ndarray:
        """Points along the needle from the guide to the tip, (M, 3) mm (empty when it is out)."""
        if self._entry is None:
            return np.empty((0, 3))
        entry, d, air = self._entry
        q = self.robot.read_joints()
        n_air = max(int(math.ceil(min(air, q[7]) / spacing_mm)), 1)
        above = entry - d * air + d * np.linspace(0.0, min(air, q[7]), n_air + 1)[:, None]
        if not self._lengths:
            return above
        s = np.linspace(0.0, self.in_tissue_mm, max(int(math.ceil(self.in_tissue_mm / spacing_mm)), 1) + 1)
        inside = path_points(entry, d, self._lengths, self._rotations, self.tissue.curvature_per_mm, s)[0]
        return np.vstack([above, inside[1:]])

    def tip_and_tangent(self) -> tuple[np.ndarray, np.ndarray]:
        """The true tip (3,) mm and its unit direction (3,)."""
        if self._entry is None or not self._lengths:
            tip = self.robot.true_needle_tip()
            t1, t2 = self.robot.true_end_points()
            return tip, needle_direction(t2 - t1, self.robot.true_calibration.needle)
        entry, d, _ = self._entry
        p, t = path_points(entry, d, self._lengths, self._rotations, self.tissue.curvature_per_mm,
                           [self.in_tissue_mm])
        return p[0], t[0]

    def true_tip(self) -> np.ndarray:
        """Where the needle tip really is, mm (3,)."""
        return self.tip_and_tangent()[0]

    def true_target(self) -> np.ndarray:
        """Where the target is now (the gland pushed along the entry direction), mm (3,)."""
        if self._entry is None:
            return self.target_mm.copy()
        return self.target_mm + self._entry[1] * gland_shift_mm(self.in_tissue_mm, self.tissue)
