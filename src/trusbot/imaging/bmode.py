"""A fast B-mode simulator: the convolution model of an ultrasound image.

The radio-frequency echo of tissue is modelled in baseband (analytic IQ): a field of
complex Gaussian scatterers (fully developed speckle) weighted by the tissue's
echogenicity, convolved with a separable point-spread function — a Gaussian pulse
envelope along depth (its axial size from the transmit bandwidth) times a Gaussian beam
across it (lateral size) — so ``IQ = PSF ⊛ scatterers``. The image is the envelope |IQ|,
attenuated with depth (α dB/cm/MHz at f MHz, both ways) and given a time-gain
compensation, then log-compressed to a dynamic range and quantised to 0–255.

A needle is a specular reflector: where its shaft lies within the elevational beam (its
distance off the image plane weighted by a Gaussian elevation profile), a coherent line
of echoes far stronger than tissue, followed by a reverberation tail (echoes repeated at
the shaft's diameter, decaying), and a shadow behind it (tissue deeper than the shaft
attenuated). It fades as it leaves the plane.

The pixel grid is (rows = depth, columns = lateral), both ``pixel_mm``; the convolution is
two 1-D passes (``scipy.ndimage``) over float32 arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ..errors import ConfigError
from ..randomness import RNGLike, as_generator

__all__ = ["BModeParameters", "NeedleEcho", "simulate_bmode"]


@dataclass(frozen=True)
class BModeParameters:
    """The scanner and the tissue of :func:`simulate_bmode`.

    Attributes
    ----------
    frequency_mhz : float
        Centre frequency, MHz (TRUS: 6–9 MHz).
    axial_fwhm_mm, lateral_fwhm_mm, elevation_fwhm_mm : float
        Full widths at half maximum of the PSF along depth and across, and of the beam
        off the image plane, mm.
    attenuation_db_cm_mhz : float
        Tissue attenuation, dB/(cm·MHz) (prostate about 0.5–0.8).
    tgc_db_cm : float
        Time-gain compensation, dB/cm of depth (partly undoes the attenuation).
    gain_db : float
        Overall gain, dB.
    dynamic_range_db : float
        Range of envelope values the display spans, dB.
    needle_db : float
        A needle echo in the plane above the tissue's mean echo, dB.
    reverberation_decay : float
        Each reverberation echo's amplitude relative to the previous one.
    shadow : float
        Fraction of the tissue echo removed behind an in-plane needle (0–1).
    needle_diameter_mm : float
        Outer diameter of the needle, mm (18 G: 1.27 mm): the reverberations' spacing.
    """

    frequency_mhz: float = 7.5
    axial_fwhm_mm: float = 0.35
    lateral_fwhm_mm: float = 0.9
    elevation_fwhm_mm: float = 1.8
    attenuation_db_cm_mhz: float = 0.6
    tgc_db_cm: float = 6.0
    gain_db: float = 0.0
    dynamic_range_db: float = 55.0
    needle_db: float = 22.0
    reverberation_decay: float = 0.45
    shadow: float = 0.7
    needle_diameter_mm: float = 1.27

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not math.isfinite(value):
                raise ConfigError(f"BModeParameters.{name} = {value} must be finite")
        for name in ("frequency_mhz", "axial_fwhm_mm", "lateral_fwhm_mm", "elevation_fwhm_mm",
                     "dynamic_range_db", "needle_diameter_mm"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"BModeParameters.{name} = {getattr(self, name)} must be > 0")
        if not (0 <= self.shadow <= 1 and 0 <= self.reverberation_decay < 1):
            raise ConfigError(f"BModeParameters: shadow {self.shadow} must be in [0, 1] and reverberation "
                              f"decay {self.reverberation_decay} in [0, 1)")


@dataclass(frozen=True)
class NeedleEcho:
    """A needle's shaft as the image sees it: points in the image plane's pixel grid.

    Attributes
    ----------
    rows, cols : ndarray, shape (M,)
        The shaft's points, pixels (fractional), from the guide to the tip, spaced at most
        a pixel apart.
    off_plane_mm : ndarray, shape (M,)
        Each point's distance off the image plane, mm.
    length_px : ndarray, shape (M,), optional
        The length of shaft each point stands for, pixels (default: the in-plane spacing; a
        needle crossing the plane needs its 3-D length, or its cross-section has none).
    """

    rows: np.ndarray
    cols: np.ndarray
    off_plane_mm: np.ndarray
    length_px: np.ndarray | None = None


_FWHM_TO_SIGMA = 1.0 / (2.0 * math.sqrt(2.0 * math.log(2.0)))


def _splat(field: np.ndarray, rows: np.ndarray, cols: np.ndarray, weights: np.ndarray) -> None:
    """Add ``weights`` at fractional pixel positions, bilinearly (in place)."""
    h, w = field.shape
    r0, c0 = np.floor(rows).astype(int), np.floor(cols).astype(int)
    fr, fc = rows - r0, cols - c0
    for dr, dc, wt in ((0, 0, (1 - fr) * (1 - fc)), (1, 0, fr * (1 - fc)), (0, 1, (1 - fr) * fc), (1, 1, fr * fc)):
        r, c = r0 + dr, c0 + dc
        ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        np.add.at(field, (r[ok], c[ok]), (weights * wt)[ok])


def simulate_bmode(shape: tuple[int, int], pixel_mm: float, *, depth0_mm: float = 0.0,
                   echogenicity: np.ndarray | None = None, needle: NeedleEcho | None = None,
                   params: BModeParameters = BModeParameters(),
                   rng: RNGLike = 0) -> np.ndarray:
    """One B-mode frame, uint8 (rows, cols): rows are depth, columns lateral.

    Parameters
    ----------
    shape : (int, int)
        Rows and columns.
    pixel_mm : float
        Pixel size along both axes, mm.
    depth0_mm : float
        Depth of row 0 from the transducer face, mm (for attenuation and gain).
    echogenicity : ndarray, shape ``shape``, optional
        The tissue's mean echo amplitude per pixel (1: the prostate; default 1 everywhere).
    needle : NeedleEcho, optional
    params : BModeParameters
    rng : int or numpy.random.Generator
        The scatterers' randomness (a seed, or a running Generator for a frame sequence).

    Returns
    -------
    ndarray, uint8, shape ``shape``
    """
    if not (math.isfinite(pixel_mm) and pixel_mm > 0):
        raise ConfigError(f"pixel_mm = {pixel_mm} must be a finite number > 0")
    gen = as_generator(rng)
    h, w = shape
    scat = gen.standard_normal((2, h, w), dtype=np.float32)
    re, im = scat[0], scat[1]
    # scatterers of unit mean power: E|z|^2 = 1 for (re + i im)/sqrt(2), the PSF normalised below
    amp = np.ones((h, w), np.float32) if echogenicity is None else np.asarray(echogenicity, np.float32)
    depth_mm = depth0_mm + pixel_mm * np.arange(h, dtype=np.float32)
    if needle is not None and len(needle.rows):
        elev = np.exp(-0.5 * (np.asarray(needle.off_plane_mm) / (params.elevation_fwhm_mm * _FWHM_TO_SIGMA)) ** 2)
        # shadow: tissue behind the shaft (greater depth, same column) loses its echo
        shade = np.zeros(w, np.float32)
        top = np.full(w, np.inf, np.float32)
        cols = np.clip(np.round(needle.cols).astype(int), 0, w - 1)
        inside = (needle.cols >= 0) & (needle.cols <= w - 1)
        np.maximum.at(shade, cols[inside], (params.shadow * elev[inside]).astype(np.float32))
        np.minimum.at(top, cols[inside], needle.rows[inside].astype(np.float32))
        behind = np.arange(h, dtype=np.float32)[:, None] > top[None, :] + params.needle_diameter_mm / pixel_mm
        amp = amp * np.where(behind, 1.0 - shade[None, :], 1.0).astype(np.float32)
        re, im = re * amp, im * amp
        # the coherent echo: one complex amplitude per point (a specular wall, constant phase),
        # pixel density normalised so that its brightness does not depend on the sampling
        if needle.length_px is not None:
            step = np.asarray(needle.length_px, float)
        else:
            step = np.hypot(np.diff(needle.rows, prepend=needle.rows[:1]),
                            np.diff(needle.cols, prepend=needle.cols[:1]))
            step[0] = np.median(step) if len(step) > 1 else 1.0
        strength = 10.0 ** (params.needle_db / 20.0) * elev * step * math.sqrt(params.lateral_fwhm_mm / pixel_mm)
        spacing = params.needle_diameter_mm / pixel_mm
        a = 1.0
        for k in range(6):
            _splat(re, needle.rows + k * spacing, needle.cols, strength * a)
            a *= params.reverberation_decay
    else:
        re, im = re * amp, im * amp
    sig_ax = params.axial_fwhm_mm * _FWHM_TO_SIGMA / pixel_mm
    sig_lat = params.lateral_fwhm_mm * _FWHM_TO_SIGMA / pixel_mm
    for part in (re, im):
        ndimage.gaussian_filter1d(part, sig_ax, axis=0, output=part, truncate=3.0)
        ndimage.gaussian_filter1d(part, sig_lat, axis=1, output=part, truncate=3.0)
    env = np.hypot(re, im)
    # the filtered field's power is sum(g^2) of each 1-D kernel: bring tissue back to unit rms
    env *= np.float32(math.sqrt(2.0 * math.sqrt(math.pi) * sig_ax * 2.0 * math.sqrt(math.pi) * sig_lat / 2.0))
    gain_db = (params.gain_db + (params.tgc_db_cm - 2.0 * params.attenuation_db_cm_mhz * params.frequency_mhz)
               * depth_mm / 10.0)
    env *= (10.0 ** (gain_db / 20.0)).astype(np.float32)[:, None]
    # log compression: 0 dB (tissue's rms at the top of the gain) maps to 2/3 of the display
    db = 20.0 * np.log10(np.maximum(env, 1e-6))
    top_db = params.dynamic_range_db / 3.0
    out = (db - (top_db - params.dynamic_range_db)) * (255.0 / params.dynamic_range_db)
    return np.clip(out, 0, 255).astype(np.uint8)
