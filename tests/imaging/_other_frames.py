"""A third B-mode generator, for the detector's tests only.

Unlike the twin's simulator (trusbot.imaging.bmode) and the benchmark's (bench/needle_frames.py,
RF pulse and Hilbert envelope): complex baseband scatterers on a grid (a speckle density given
as the fraction of cells holding one, so sub-Rayleigh speckle when small), a separable Gaussian
point-spread function applied to the complex field (no carrier), the needle as a coherent line
of constant phase with one reverberation and a shadow, a depth gain in dB/mm, and a log
compression of a chosen dynamic range with an offset that may saturate the brightest echoes.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage


def other_frame(rng: np.random.Generator, *, shape=(360, 400), pixel_mm=0.14, needle=True, entry=(20.0, 150.0),
                angle_deg=5.0, length_mm=35.0, needle_db=22.0, density=0.5, gain_db_per_mm=0.0, dr_db=45.0,
                offset_db=0.0, spots=(), arc=None, psf_mm=(0.18, 0.45)):
    """One uint8 frame and the true tip (column·S, row·S) mm (None without a needle).

    ``entry`` is (column, row) px of the visible shaft's start; ``spots`` (column, row, radius px,
    dB) bright calcifications; ``arc`` (centre column, centre row, radius px, dB) a bright rim.
    """
    h, w = shape
    S = pixel_mm
    occupied = rng.uniform(size=shape) < density
    field = (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)) * occupied
    rows, cols = np.mgrid[0:h, 0:w].astype(float)
    tissue_rms = np.sqrt(density * 2.0)
    for c0, r0, rad, db in spots:
        field[(rows - r0) ** 2 + (cols - c0) ** 2 < rad ** 2] += tissue_rms * 10 ** (db / 20)
    if arc is not None:
        c0, r0, rad, db = arc
        rim = np.abs(np.hypot(rows - r0, cols - c0) - rad) < 1.0
        field[rim] += tissue_rms * 10 ** (db / 20) * np.exp(1j * rng.uniform(0, 2 * np.pi, rim.sum()))
    tip = None
    if needle:
        t = np.arange(0.0, length_mm / S, 0.25)
        a = np.radians(angle_deg)
        nc, nr = entry[0] + t * np.cos(a), entry[1] + t * np.sin(a)
        ok = (nc >= 0) & (nc < w - 1) & (nr >= 0) & (nr < h - 3)
        nc, nr = nc[ok], nr[ok]
        amp = tissue_rms * 10 ** (needle_db / 20)
        depth_at = np.interp(cols[0], nc, nr, left=np.inf, right=np.inf)
        field *= np.where(rows > depth_at[None, :] + 2, 0.45, 1.0)  # the shadow
        line = np.zeros(shape)
        reverb = 1.2 / S
        for k, gain in ((0.0, 1.0), (reverb, 0.3)):
            np.add.at(line, (np.round(nr + k).astype(int).clip(0, h - 1), np.round(nc).astype(int)), gain)
        field += amp * line * 0.25 / max(line.max(), 1e-9) * 4.0
        tip = (float(nc[-1] * S), float(nr[-1] * S))
    sig = (psf_mm[0] / S, psf_mm[1] / S)
    env = np.abs(ndimage.gaussian_filter(field.real, sig) + 1j * ndimage.gaussian_filter(field.imag, sig))
    env *= 10 ** (gain_db_per_mm * rows * S / 20)
    db = 20 * np.log10(np.maximum(env / np.median(env), 1e-6))
    img = (db + offset_db + 0.55 * dr_db) / dr_db
    return (np.clip(img, 0, 1) * 255).astype(np.uint8), tip
