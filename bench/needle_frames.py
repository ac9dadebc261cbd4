"""Sagittal TRUS frames from a generator written for the needle-detection benchmark only.

Not the twin's simulator (trusbot.imaging.bmode) and sharing no code with it: point
scatterers of random density and amplitude (from sub-Rayleigh to Rayleigh speckle), a
real RF pulse (a cosine-modulated Gaussian along depth, a sinc² beam across) convolved
by FFT, the envelope by the Hilbert transform of the RF along depth, additive electronic
noise, a depth gain that may over- or under-compensate, and a compression drawn from a log
law of 40–65 dB or a power law. Anatomy that could pass for a needle: a hypoechoic gland
with a bright, curved capsule, calcifications with shadows. The needle: a circular arc
(radius 0.4 m to straight) at an angle of up to ±15°, 10–30 dB above tissue, its tail of
2–6 reverberations of random spacing and decay, a shadow of random depth.

    frame, truth = make_frame(rng, needle=True)

``truth["tip_mm"]`` and ``truth["entry_mm"]`` are (column·S, row·S) of the tip and of the
visible shaft's start, ``truth["pixel_mm"]`` the pixel size.
"""

from __future__ import annotations

import numpy as np
from scipy import signal


def _pulse(pixel_mm: float, rng: np.random.Generator) -> np.ndarray:
    """A 2-D RF point-spread function (rows: depth, cols: lateral)."""
    f_mhz = rng.uniform(5.0, 9.0)
    wavelength = 1.54 / f_mhz  # mm
    cycles = rng.uniform(1.5, 3.0)
    sd_ax = cycles * wavelength / 2.355
    z = np.arange(-4 * sd_ax, 4 * sd_ax + pixel_mm, pixel_mm)
    # sampled below Nyquist the carrier aliases; keep it at most 0.4 cycles a pixel (as a scan converter)
    carrier = min(2.0 / wavelength, 0.4 / pixel_mm)
    axial = np.exp(-0.5 * (z / sd_ax) ** 2) * np.cos(2 * np.pi * carrier * z)
    width = rng.uniform(0.6, 1.4)  # lateral -6 dB width, mm
    x = np.arange(-2.5 * width, 2.5 * width + pixel_mm, pixel_mm)
    lateral = np.sinc(x / width) ** 2
    return np.outer(axial, lateral)


def make_frame(rng: np.random.Generator, *, needle: bool = True, shape: tuple[int, int] | None = None,
               pixel_mm: float | None = None) -> tuple[np.ndarray, dict]:
    """One uint8 frame and its truth."""
    S = float(rng.uniform(0.1, 0.25)) if pixel_mm is None else pixel_mm
    h, w = shape if shape is not None else (int(rng.integers(400, 600)), int(rng.integers(400, 600)))
    rows, cols = np.mgrid[0:h, 0:w]
    # tissue: point scatterers, density 0.2-3 per pixel, amplitudes log-normal
    density = rng.uniform(0.2, 3.0)
    n = rng.poisson(density * h * w)
    field = np.zeros((h, w))
    pr, pc = rng.integers(0, h, n), rng.integers(0, w, n)
    np.add.at(field, (pr, pc), rng.lognormal(0.0, rng.uniform(0.2, 0.8), n) * rng.choice([-1.0, 1.0], n))
    # gland: an ellipse, hypoechoic by 2-6 dB, with a bright capsule rim
    cy, cx = rng.uniform(0.3, 0.7) * h, rng.uniform(0.3, 0.7) * w
    ay, ax = rng.uniform(0.25, 0.45) * h, rng.uniform(0.3, 0.6) * w
    e = ((rows - cy) / ay) ** 2 + ((cols - cx) / ax) ** 2
    echo = np.where(e < 1, 10 ** (-rng.uniform(2, 6) / 20), 1.0)
    rim = np.abs(np.sqrt(e) - 1.0) * min(ay, ax) * S < rng.uniform(0.2, 0.5)
    echo = echo * np.where(rim, 10 ** (rng.uniform(4, 10) / 20), 1.0)
    field *= echo
    # calcifications: bright spots that shadow
    shade = np.ones((h, w))
    for _ in range(int(rng.integers(0, 4))):
        r0, c0 = rng.uniform(0.1, 0.9) * h, rng.uniform(0.1, 0.9) * w
        rad = rng.uniform(0.3, 1.0) / S
        spot = (rows - r0) ** 2 + (cols - c0) ** 2 < rad ** 2
        field[spot] += rng.uniform(5, 15) * rng.choice([-1.0, 1.0], int(spot.sum()))
        shade[(rows > r0 + rad) & (np.abs(cols - c0) < rad)] *= rng.uniform(0.3, 0.8)
    truth: dict = {"pixel_mm": S, "needle": needle}
    if needle:
        angle = np.radians(rng.uniform(-15, 15))
        radius_mm = rng.choice([np.inf, rng.uniform(400, 3000)])
        bend = 0.0 if np.isinf(radius_mm) else rng.choice([-1, 1]) / (radius_mm / S)
        r_entry = rng.uniform(0.25, 0.75) * h
        length = rng.uniform(0.35, 0.9) * w  # visible length, pixels along columns
        t = np.arange(0.0, length, 0.5)
        nr = r_entry + np.tan(angle) * t + 0.5 * bend * t ** 2
        nc = t.copy()
        keep = (nr > 5) & (nr < h - 5)
        nr, nc = nr[keep], nc[keep]
        if len(nr) < 40:
            return make_frame(rng, needle=needle, shape=shape, pixel_mm=pixel_mm)
        needle_db = rng.uniform(10, 30)
        truth["needle_db"] = float(needle_db)
        amp = 10 ** (needle_db / 20) * np.sqrt(density) * 3.0
        spacing = rng.uniform(0.8, 1.6) / S
        decay = rng.uniform(0.2, 0.6)
        thick = rng.uniform(0.3, 0.8) / S  # the reflecting wall's apparent thickness
        for k in range(int(rng.integers(2, 7))):
            for dr in np.arange(0.0, thick, 0.5):
                ri = np.round(nr + k * spacing + dr).astype(int)
                ok = ri < h
                np.add.at(field, (ri[ok], np.round(nc[ok]).astype(int)), amp * decay ** k * 0.5)
        # shadow below the shaft
        depth_of = np.full(w, np.inf)
        np.minimum.at(depth_of, np.round(nc).astype(int), nr)
        shade *= np.where(rows > depth_of[None, :] + thick + 2, rng.uniform(0.2, 0.8), 1.0)
        truth["tip_mm"] = (float(nc[-1] * S), float(nr[-1] * S))
        truth["entry_mm"] = (float(nc[0] * S), float(nr[0] * S))
        truth["radius_mm"] = float(radius_mm)
    field *= shade
    rf = signal.fftconvolve(field, _pulse(S, rng), mode="same")
    env = np.abs(signal.hilbert(rf, axis=0))
    env += rng.uniform(0.0, 0.05) * env.std() * rng.standard_normal(env.shape)  # electronic noise
    env = np.abs(env)
    depth = rows * S
    env *= 10 ** (rng.uniform(-0.6, 0.6) * depth / 20)  # gain left over after TGC, dB/mm
    env /= np.percentile(env, 50)
    if rng.uniform() < 0.7:
        dr = rng.uniform(40, 65)
        img = (20 * np.log10(np.maximum(env, 1e-9)) + rng.uniform(0.4, 0.7) * dr) / dr
    else:
        img = (env / np.percentile(env, 99.5)) ** rng.uniform(0.3, 0.5)
    img = np.clip(img * rng.uniform(0.8, 1.1), 0, 1)
    return (img * 255).astype(np.uint8), truth
