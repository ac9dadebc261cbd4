"""A model of the optical tracker (laser tracker with SMRs) that measures the twin.

Default noise σ = 0.015 mm per axis: the Leica AT960 used in the paper (§4) is
specified at ±(15 µm + 6 µm/m) for a point (its MPE); at the ~1 m working
distance of the set-up the distance term adds ~0.006 mm, which we fold into the
default rather than model separately.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ConfigError

__all__ = ["OpticalTracker"]


@dataclass
class OpticalTracker:
    """Gaussian tracker noise, optional outliers, and the tracker's own frame.

    Attributes
    ----------
    sigma_mm : float
        Noise per axis, mm.
    outlier_probability : float
        Chance that a reading is an outlier (a mis-seated SMR, a beam break).
    outlier_sigma_mm : float
        Per-axis spread of an outlier's extra error, mm.
    tracker_from_base : ndarray, shape (4, 4)
        Homogeneous registration: tracker coordinates of a base-frame point.
    rng : numpy.random.Generator
        Its noise stream (a Generator: it holds the state of a running tracker).
    """

    sigma_mm: float = 0.015
    outlier_probability: float = 0.0
    outlier_sigma_mm: float = 1.0
    tracker_from_base: np.ndarray = field(default_factory=lambda: np.eye(4))
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))

    def __post_init__(self) -> None:
        if not (np.isfinite(self.sigma_mm) and self.sigma_mm >= 0):
            raise ConfigError(f"tracker sigma_mm = {self.sigma_mm} must be a finite number >= 0")
        if not 0 <= self.outlier_probability <= 1:
            raise ConfigError(f"outlier_probability = {self.outlier_probability} must lie in [0, 1]")
        T = np.asarray(self.tracker_from_base, float)
        if T.shape != (4, 4) or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9):
            raise ConfigError("tracker_from_base must be a 4x4 rigid transform")
        self.tracker_from_base = T

    def measure(self, points_base: np.ndarray) -> np.ndarray:
        """Noisy readings of base-frame points, in the tracker frame, shape (..., 3)."""
        p = np.asarray(points_base, float)
        T = self.tracker_from_base
        ideal = p @ T[:3, :3].T + T[:3, 3]
        noise = self.rng.normal(0.0, self.sigma_mm, ideal.shape) if self.sigma_mm > 0 else 0.0
        out = ideal + noise
        if self.outlier_probability > 0:
            hit = self.rng.random(ideal.shape[:-1]) < self.outlier_probability
            out = out + hit[..., None] * self.rng.normal(0.0, self.outlier_sigma_mm, ideal.shape)
        return out

    def to_base(self, points_tracker: np.ndarray) -> np.ndarray:
        """Tracker-frame readings expressed in the base frame (the registration inverted)."""
        T = self.tracker_from_base
        return (np.asarray(points_tracker, float) - T[:3, 3]) @ T[:3, :3]

    def measure_in_base(self, points_base: np.ndarray) -> np.ndarray:
        """Measure, then express in the base frame through the known registration."""
        return self.to_base(self.measure(points_base))
