"""Finding the needle's shaft and tip in a sagittal TRUS frame.

The frame's columns run along the probe axis and its rows are depth; the needle advances
towards increasing column (``direction="right"``) or decreasing. The method assumes
only what holds for any B-mode frame of a needle — a long, thin, nearly straight ridge
brighter than the speckle around it, ending at the tip — and nothing of a simulator:

1. **Ridge filter.** The frame, scaled by its own robust range, is smoothed at the
   needle's scales (a thin wall and a bright needle's wide band) and its Hessian's most
   negative eigenvalue (a bright line across) less the other's magnitude (blobs) is the
   ridge strength, the larger of the two scale-normalised ones.
2. **Line (RANSAC).** Lines through pairs of the strongest ridge pixels are scored by the
   ridge strength of the pixels within 0.5 mm; the best is refined to a quadratic (a bent
   needle) by weighted least squares on the pixels near it, in narrowing bands; then moved up
   to the shallowest line of the comb it may belong to (a wall's thickness and the
   reverberations lie deeper than the shaft's first echo).
3. **Tip.** The curve's profile (the brightest of a 2-pixel band across, smoothed over
   1 mm along) is compared with parallel background lines 2–4 mm on the shallow side
   (away from the shadow and the reverberations): the shaft is the longest run standing
   2.5 sd of the background above it, bridging gaps under 1.5 mm (speckle dropouts). The tip is where the
   linearised display (taken as a 50-dB log compression: the half-amplitude point moves
   by a fifth of the PSF's width if it is 40 or 60 dB) falls to half-way between the
   background and the shaft's last 3 mm, interpolated to a sub-pixel.
4. **Found?** Only if the run is at least :data:`MIN_LENGTH_MM` long, its contrast-to-noise
   ratio times √(length in mm) is at least :data:`MIN_SCORE`, and it bends no more than
   steel can (radius ≥ :data:`MIN_RADIUS_MM`: a capsule is rounder); otherwise ``found`` is
   false and no tip is given.

The tip's covariance combines the edge's width along the shaft (divided by the
contrast-to-noise ratio) and the fit's residual across it, with a pixel's quantisation
in both (a model, to be checked against its errors: bench/imaging.py reports the z²).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy import ndimage

from ..errors import ConfigError
from ..randomness import RNGLike, as_generator

__all__ = ["NeedleDetection", "detect_needle", "CrossSection", "detect_cross_section", "MIN_SCORE",
           "MIN_RADIUS_MM", "MIN_LENGTH_MM", "MIN_SPOT_CNR"]

#: Shortest shaft that counts as a needle, mm.
MIN_LENGTH_MM = 5.0
#: Smallest score of a shaft: its contrast-to-noise ratio times the square root of its length in mm
#: (the contrast of a line of L mm averaged over ~L speckle cells of ~1 mm).
MIN_SCORE = 10.0
#: Smallest radius of curvature of a needle's shaft, mm (18-G steel in tissue bends with metres; a
#: capsule or vessel wall with tens of millimetres).
MIN_RADIUS_MM = 150.0
_ASSUMED_DYNAMIC_RANGE_DB = 50.0
_RUN_SD = 2.5
_RUN_GAP_MM = 1.5


@dataclass(frozen=True)
class NeedleDetection:
    """What :func:`detect_needle` found.

    Attributes
    ----------
    found : bool
    tip_mm : ndarray, shape (2,) or None
        The tip at (column·S, row·S), mm.
    direction : ndarray, shape (2,) or None
        Unit direction of the shaft at the tip, towards the tip, in (column, row).
    entry_mm : ndarray, shape (2,) or None
        The other end of the visible shaft, mm.
    covariance_mm2 : ndarray, shape (2, 2) or None
        Covariance of ``tip_mm``, mm².
    confidence : float
        0–1: how clearly the shaft stands out (0 when not found).
    cnr : float
        The shaft's contrast-to-noise ratio (of the best line, found or not).
    length_mm : float
        Length of the visible shaft, mm.
    reason : str
        Why no needle was found ("" when found).
    curve : ndarray, shape (3,) or None
        Quadratic n(t) = c0 + c1 t + c2 t² across the fitted line, pixels (see ``frame``).
    frame : ndarray, shape (3, 2) or None
        Origin, unit along-line and unit normal of the curve's (t, n) in (column, row) pixels.
    """

    found: bool
    tip_mm: np.ndarray | None
    direction: np.ndarray | None
    entry_mm: np.ndarray | None
    covariance_mm2: np.ndarray | None
    confidence: float
    cnr: float
    length_mm: float
    reason: str = ""
    curve: np.ndarray | None = None
    frame: np.ndarray | None = None

    def to_dict(self) -> dict:
        """JSON-ready form (``trusbot detect-needle --json``)."""
        def lst(a):
            return None if a is None else np.asarray(a).tolist()
        return {"found": self.found, "tip_mm": lst(self.tip_mm), "direction": lst(self.direction),
                "entry_mm": lst(self.entry_mm), "covariance_mm2": lst(self.covariance_mm2),
                "confidence": self.confidence, "cnr": self.cnr, "length_mm": self.length_mm,
                "reason": self.reason}

    def curve_points_mm(self, pixel_mm: float, n: int = 50) -> np.ndarray:
        """Points (n, 2) of the visible shaft from entry to tip, (column·S, row·S) mm (empty if not found)."""
        if not self.found or self.curve is None or self.frame is None or self.tip_mm is None \
                or self.entry_mm is None:
            return np.empty((0, 2))
        o, ta, no = self.frame
        t0 = float((self.entry_mm / pixel_mm - o) @ ta)
        t1 = float((self.tip_mm / pixel_mm - o) @ ta)
        t = np.linspace(t0, t1, n)
        return (o + t[:, None] * ta + np.polyval(self.curve[::-1], t)[:, None] * no) * pixel_mm


def _not_found(reason: str, cnr: float = 0.0, length: float = 0.0) -> NeedleDetection:
    return NeedleDetection(False, None, None, None, None, 0.0, cnr, length, reason)


def _check(image, pixel_mm: float, direction: str) -> np.ndarray:
    if direction not in ("right", "left"):
        raise ConfigError(f"insertion direction {direction!r} must be 'right' or 'left'")
    if not (isinstance(pixel_mm, (int, float)) and math.isfinite(pixel_mm) and 0.01 <= pixel_mm <= 2.0):
        raise ConfigError(f"pixel size {pixel_mm!r} mm is not a TRUS pixel (need 0.01 to 2 mm)")
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):  # an RGB(A) rendering of a grey frame
        img = img[..., :3].mean(axis=2)
    if img.ndim != 2 or not np.issubdtype(img.dtype, np.number) or np.issubdtype(img.dtype, np.complexfloating):
        raise ConfigError(f"a frame must be a 2-D grey image of real numbers, got shape {img.shape} of {img.dtype}")
    if min(img.shape) < 32:
        raise ConfigError(f"a frame of {img.shape[0]} x {img.shape[1]} pixels is too small (need 32 x 32)")
    if not np.all(np.isfinite(img)):
        bad = np.argwhere(~np.isfinite(img))[0]
        raise ConfigError(f"the frame has non-finite pixels (first at row {bad[0]}, column {bad[1]})")
    return img.astype(np.float32)


def _sample(img: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    return ndimage.map_coordinates(img, [rows, cols], order=1, mode="nearest")


def detect_needle(image, pixel_mm: float, direction: Literal["right", "left"] = "right", *,
                  rng: RNGLike = 0) -> NeedleDetection:
    """Find the needle's shaft and tip in a sagittal frame.

    Parameters
    ----------
    image : array_like, shape (rows, cols)
        Grey frame (any real dtype; RGB is averaged), rows = depth, columns along the probe axis.
    pixel_mm : float
        Pixel size, mm (both axes), 0.01–2.
    direction : {"right", "left"}
        The needle advances towards increasing (``right``) or decreasing column.
    rng : int or numpy.random.Generator
        The RANSAC draws (a fixed seed by default: the result is deterministic for a frame).

    Returns
    -------
    NeedleDetection

    Raises
    ------
    ConfigError
        Not a 2-D real image, non-finite pixels, a frame under 32 × 32, a pixel size outside
        0.01–2 mm, or an unknown direction.
    """
    img = _check(image, pixel_mm, direction)
    small = img[::4, ::4]
    lo, hi = np.percentile(small, [1.0, 99.9])
    if not hi > lo:
        return _not_found("the frame is uniform")
    img = np.clip((img - lo) / (hi - lo), 0.0, 1.0)
    S_full = float(pixel_mm)
    # ridge and line on a frame binned to pixels of about 0.3 mm (the needle is 1.27 mm thick)
    f = max(int(round(0.3 / S_full)), 1)
    h_f, w_f = (img.shape[0] // f) * f, (img.shape[1] // f) * f
    work = img[:h_f, :w_f].reshape(h_f // f, f, w_f // f, f).mean(axis=(1, 3)) if f > 1 else img
    S = S_full * f
    # 1. ridge strength at the needle's scale (~0.35 mm across, twice that along the columns)
    # two scales: a thin wall (0.35 mm) and a bright needle's wide band (1 mm), scale-normalised (σ²)
    ridge = np.maximum(_ridge(work, max(0.35 / S, 1.0)), _ridge(work, max(1.0 / S, 1.0)))
    # 2. RANSAC over the strongest pixels
    flat = ridge.ravel()
    k = min(1500, flat.size // 20)
    idx = np.argpartition(flat, -k)[-k:]
    weights = flat[idx]
    if not weights.max() > 0:
        return _not_found("no ridge in the frame")
    pts = np.column_stack(np.unravel_index(idx, ridge.shape)).astype(float)  # (row, col)
    gen = as_generator(rng)
    p = weights / weights.sum()
    n_lines = 300
    a = gen.choice(k, n_lines, p=p)
    b = gen.choice(k, n_lines, p=p)
    d = pts[b] - pts[a]
    length = np.hypot(d[:, 0], d[:, 1])
    keep = length > 3.0 / S
    if not keep.any():
        return _not_found("no ridge longer than 3 mm")
    a, d, length = a[keep], d[keep], length[keep]
    normal = np.column_stack([-d[:, 1], d[:, 0]]) / length[:, None]
    dist = np.abs((pts[:, 0][None, :] - pts[a, 0][:, None]) * normal[:, 0:1]
                  + (pts[:, 1][None, :] - pts[a, 1][:, None]) * normal[:, 1:2])
    score = (dist < 0.5 / S) @ weights
    best = int(np.argmax(score))
    origin = pts[a[best]]
    along = d[best] / length[best]
    if along[1] < 0:  # t increases with column
        along = -along
    nrm = np.array([-along[1], along[0]])
    if nrm[0] < 0:  # n increases with depth (row)
        nrm = -nrm
    # refine: a quadratic n(t) on the ridge pixels near the line, twice
    cand = ridge > 0.25 * np.percentile(weights, 50)
    rr, cc = np.nonzero(cand)
    w_all = ridge[rr, cc]
    rel = np.column_stack([rr, cc]) - origin
    t_all = rel @ along
    n_all = rel @ nrm
    coef = np.zeros(3)
    for band in (1.0, 0.7, 0.5, 0.35):
        near = np.abs(n_all - np.polyval(coef[::-1], t_all)) < band / S
        if near.sum() < 10:
            return _not_found("too few ridge pixels along the best line")
        tt, nn, ww = t_all[near], n_all[near], w_all[near]
        span = tt.max() - tt.min()
        deg = 2 if span * S > 5.0 else 1
        fit = np.polyfit(tt, nn, deg, w=np.sqrt(ww))[::-1]
        coef = np.zeros(3)
        coef[: len(fit)] = fit
    resid = nn - np.polyval(coef[::-1], tt)
    resid_rms = float(np.sqrt(np.average(resid ** 2, weights=ww))) * f
    # back to the full frame's pixels: a binned pixel's centre is (f − 1)/2 into its block
    origin = origin * f + 0.5 * (f - 1)
    coef = coef * np.array([f, 1.0, 1.0 / f])
    tt, span = tt * f, span * f
    S = S_full
    h, w = img.shape
    g0 = ndimage.gaussian_filter(img, max(0.15 / S, 0.6))
    # the shaft is the first (shallowest) echo: a wall's thickness and the reverberations lie deeper, and
    # the line found may be one of them. Move the curve up to the shallowest offset (within 4 mm) still
    # half-way between the tissue above and the brightest line of the comb.
    t_in = np.linspace(tt.min(), tt.max(), 64)
    offsets = np.arange(-4.0 / S, 0.5 / S + 1e-9, 0.5)
    n_in = np.polyval(coef[::-1], t_in)
    level = np.array([np.mean(_sample(g0, origin[0] + t_in * along[0] + (n_in + o) * nrm[0],
                                      origin[1] + t_in * along[1] + (n_in + o) * nrm[1])) for o in offsets])
    tissue, brightest = float(np.median(level[offsets <= -3.0 / S])), float(level.max())
    first = int(np.flatnonzero(level >= tissue + 0.5 * (brightest - tissue))[0])
    crest = first + int(np.argmax(level[first:first + int(1.0 / S / 0.5) + 1]))  # its crest, within 1 mm
    coef = coef.copy()
    coef[0] += offsets[crest]
    # 3. the profile along the curve, over the whole frame
    step = 0.5
    corners = np.array([[0, 0], [0, w - 1], [h - 1, 0], [h - 1, w - 1]], float) - origin
    t_lo, t_hi = (corners @ along).min(), (corners @ along).max()
    t = np.arange(t_lo, t_hi, step)
    n_t = np.polyval(coef[::-1], t)
    base = origin + t[:, None] * along + n_t[:, None] * nrm
    inside = (base[:, 0] >= 0) & (base[:, 0] <= h - 1) & (base[:, 1] >= 0) & (base[:, 1] <= w - 1)
    t, base = t[inside], base[inside]
    if len(t) < 10:
        return _not_found("the best line leaves the frame at once")
    across = np.arange(-1.0, 1.01, 0.5)
    smooth = max(int(round(1.0 / S / step)), 1)  # along the line: a millimetre
    prof = np.max([_sample(g0, base[:, 0] + o * nrm[0], base[:, 1] + o * nrm[1]) for o in across], axis=0)
    prof = ndimage.uniform_filter1d(prof, smooth)
    # background: lines 2–4 mm on the shallow side (or the deep side if the line is near the top), smoothed
    # along as the profile is, so that their spread is the profile's noise
    side = -1.0 if np.median(base[:, 0]) > 4.5 / S else 1.0
    bg_lines = np.array([ndimage.uniform_filter1d(np.max([_sample(g0, base[:, 0] + (side * o / S + a) * nrm[0],
                                                                  base[:, 1] + (side * o / S + a) * nrm[1])
                                                          for a in across], axis=0), smooth)
                         for o in (2.0, 3.0, 4.0)])
    bg_mean, bg_sd = float(bg_lines.mean()), max(float(bg_lines.std()), 1e-6)
    # the shaft: the longest run standing _RUN_SD sd above the background, bridging gaps under _RUN_GAP_MM
    on = prof > bg_mean + _RUN_SD * bg_sd
    runs = _runs(on, max_gap=int(round(_RUN_GAP_MM / S / step)))
    if not runs:
        return _not_found("no line stands out of the background", 0.0, 0.0)
    i0, i1 = max(runs, key=lambda r: r[1] - r[0])
    length_mm = float((t[i1] - t[i0]) * S)
    # the contrast against the background's own spread along one line (its pixels' scatter, smoothed as above)
    pix_sd = max(float(np.std(bg_lines[0])), 1e-6)
    cnr = float((prof[i0:i1 + 1].mean() - bg_mean) / pix_sd)
    score = cnr * math.sqrt(max(length_mm, 0.0))
    radius_mm = math.inf if abs(coef[2]) < 1e-12 else S / (2.0 * abs(coef[2]))
    if length_mm < MIN_LENGTH_MM:
        return _not_found(f"the brightest line is {length_mm:.1f} mm long (need {MIN_LENGTH_MM} mm)", cnr, length_mm)
    if score < MIN_SCORE:
        return _not_found(f"the brightest line's contrast-to-noise ratio {cnr:.2f} over {length_mm:.1f} mm scores "
                          f"{score:.1f} (need {MIN_SCORE})", cnr, length_mm)
    if radius_mm < MIN_RADIUS_MM:
        return _not_found(f"the brightest line bends with a radius of {radius_mm:.0f} mm (a steel needle: at least "
                          f"{MIN_RADIUS_MM:.0f} mm): a tissue boundary", cnr, length_mm)
    # the tip: the half-amplitude crossing (display linearised) after the shaft's last 3 mm, at the run's end
    scale = _ASSUMED_DYNAMIC_RANGE_DB / 20.0 * math.log(10.0)
    lin = np.exp(scale * (prof - bg_mean))
    k_dir = 1 if direction == "right" else -1
    end = i1 if direction == "right" else i0
    entry_t = t[i0] if direction == "right" else t[i1]
    back = max(int(round(3.0 / S / step)), 2)
    local = lin[max(end - back, i0): end + 1] if direction == "right" else lin[end: min(end + back, i1) + 1]
    top = float(np.median(local))
    half = 1.0 + 0.5 * (top - 1.0)
    j = end
    while 0 <= j + k_dir < len(t) and lin[j + k_dir] > half:
        j += k_dir
    while j - k_dir >= 0 and j - k_dir < len(t) and lin[j] <= half and (j - end) * k_dir > -back:
        j -= k_dir
    nxt = min(max(j + k_dir, 0), len(t) - 1)
    frac = 0.0 if nxt == j or lin[j] == lin[nxt] else float(np.clip((lin[j] - half) / (lin[j] - lin[nxt]), 0, 1))
    tip_t = t[j] + (t[nxt] - t[j]) * frac

    def point(tv: float) -> np.ndarray:
        rc = origin + tv * along + np.polyval(coef[::-1], tv) * nrm
        return np.array([rc[1], rc[0]])  # (column, row) pixels

    slope = coef[1] + 2 * coef[2] * tip_t
    tangent_rc = along + slope * nrm
    tangent_rc /= np.linalg.norm(tangent_rc)
    sign = 1.0 if direction == "right" else -1.0
    tangent = sign * np.array([tangent_rc[1], tangent_rc[0]])
    # edge width (75 % → 25 % of the fall) along the shaft, pixels
    lvl = (lin - 1.0) / max(top - 1.0, 1e-9)
    jj = kk = j
    while 0 < jj < len(t) - 1 and lvl[jj] > 0.25 and abs(jj - j) < 40:
        jj += k_dir
    while 0 < kk < len(t) - 1 and lvl[kk] < 0.75 and abs(kk - j) < 40:
        kk -= k_dir
    edge_px = abs(t[jj] - t[kk])
    q = S / math.sqrt(12.0)
    sd_along = math.hypot(edge_px * S / 1.35 / math.sqrt(max(cnr, 1.0)), q)
    sd_across = math.hypot(resid_rms * S / math.sqrt(max(len(tt) / max(span, 1.0), 1.0)), q)
    tn = tangent / np.linalg.norm(tangent)
    nn_ = np.array([-tn[1], tn[0]])
    cov = sd_along ** 2 * np.outer(tn, tn) + sd_across ** 2 * np.outer(nn_, nn_)
    confidence = float(1.0 - math.exp(-((score / MIN_SCORE) ** 2)))
    return NeedleDetection(True, point(tip_t) * S, tangent, point(entry_t) * S, cov, confidence, cnr, length_mm,
                           "", coef, np.array([[origin[1], origin[0]], [along[1], along[0]], [nrm[1], nrm[0]]]))


def _ridge(work: np.ndarray, sr: float) -> np.ndarray:
    """Bright-line strength at scale ``sr`` pixels: −λ_min − |λ_max| of the smoothed Hessian, times sr²."""
    g = ndimage.gaussian_filter(work, (sr, 2.0 * sr), truncate=2.5)
    grr = np.zeros_like(g)
    gcc = np.zeros_like(g)
    grr[1:-1] = g[2:] - 2 * g[1:-1] + g[:-2]
    gcc[:, 1:-1] = g[:, 2:] - 2 * g[:, 1:-1] + g[:, :-2]
    grc = np.gradient(np.gradient(g, axis=0), axis=1)
    half_tr, det_part = 0.5 * (grr + gcc), np.sqrt((0.5 * (grr - gcc)) ** 2 + grc ** 2)
    return np.maximum(-(half_tr - det_part) - np.abs(half_tr + det_part), 0.0) * (sr * sr)


def _runs(mask: np.ndarray, max_gap: int) -> list[tuple[int, int]]:
    """(first, last) index of each run of True, runs joined across gaps of at most ``max_gap``."""
    on = np.flatnonzero(mask)
    if len(on) == 0:
        return []
    breaks = np.flatnonzero(np.diff(on) > max_gap + 1)
    starts = np.concatenate([[on[0]], on[breaks + 1]])
    ends = np.concatenate([on[breaks], [on[-1]]])
    return list(zip(starts.tolist(), ends.tolist()))


@dataclass(frozen=True)
class CrossSection:
    """The needle's cross-section in a transverse frame (:func:`detect_cross_section`).

    Attributes
    ----------
    found : bool
    centre_mm : ndarray, shape (2,) or None
        The needle's axis at (column·S, row·S), mm: the bright top wall plus half the diameter.
    covariance_mm2 : ndarray, shape (2, 2) or None
    cnr : float
        The peak's contrast over the frame's robust spread.
    """

    found: bool
    centre_mm: np.ndarray | None
    covariance_mm2: np.ndarray | None
    cnr: float


#: Smallest peak contrast (in robust sd of the filtered frame) of a needle's cross-section.
MIN_SPOT_CNR = 6.0


def detect_cross_section(image, pixel_mm: float, *, diameter_mm: float = 1.27) -> CrossSection:
    """Find a needle crossing a transverse frame: the brightest compact spot standing out of the speckle.

    The frame is smoothed at the needle's size, its slowly varying background (a 3-mm
    Gaussian) removed, and the peak accepted when it stands :data:`MIN_SPOT_CNR` robust
    standard deviations above the rest. Raises as :func:`detect_needle` on bad input.
    """
    img = _check(image, pixel_mm, "right")
    S = float(pixel_mm)
    g = ndimage.gaussian_filter(img, max(0.4 / S, 1.0))
    g = g - ndimage.gaussian_filter(g, 3.0 / S)
    peak = np.unravel_index(int(np.argmax(g)), g.shape)
    sample = g[::3, ::3]
    med = float(np.median(sample))
    mad = float(np.median(np.abs(sample - med))) * 1.4826
    cnr = float((g[peak] - med) / max(mad, 1e-9))
    if cnr < MIN_SPOT_CNR:
        return CrossSection(False, None, None, cnr)
    r0, c0 = peak
    win = g[max(r0 - 2, 0): r0 + 3, max(c0 - 2, 0): c0 + 3]
    w = np.maximum(win - win.min(), 0)
    rr, cc = np.mgrid[max(r0 - 2, 0): max(r0 - 2, 0) + win.shape[0], max(c0 - 2, 0): max(c0 - 2, 0) + win.shape[1]]
    r, c = float((rr * w).sum() / w.sum()), float((cc * w).sum() / w.sum())
    sd = math.hypot(0.5 * S * 4.0 / max(cnr / MIN_SPOT_CNR, 1.0), S / math.sqrt(12.0))
    return CrossSection(True, np.array([c * S, r * S + 0.5 * diameter_mm]), np.eye(2) * sd * sd, cnr)
