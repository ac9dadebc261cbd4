"""Finding the needle's shaft and tip in a sagittal TRUS frame.

The frame's columns run along the probe axis and its rows are depth; the needle advances
towards increasing column (``direction="right"``; a ``left`` frame is mirrored first). The
method assumes only what holds for any B-mode frame of a needle — a long, thin, nearly
straight specular line brighter than the speckle around it, ending at the tip — and
measures everything else (the speckle's level, spread and cell size) on the frame itself,
so that another gain, compression, speckle or point-spread function changes no threshold:

1. **Speckle units (coarse).** The frame, binned to pixels of about :data:`COARSE_MM`, less
   the mean of the tissue 1–3 mm above each pixel, over the speckle's robust spread at its
   depth, averaged over 2 mm along the columns and put in units of its own spread again, is
   ``z``: 0 and 1 in any speckle, whatever the gain or the depth (:func:`_speckle_units`).
2. **Line (Hough).** The crests of ``z`` (a pixel above its neighbours in depth, and above
   :data:`CREST_Z` or one of its column's two highest, as a shaft in bright haze is) vote,
   weighted by their ``z`` (capped, so that a calcification cannot outvote a shaft), for
   straight lines within :data:`MAX_ANGLE_DEG` of the probe axis; each of the
   :data:`_N_PEAKS` best peaks is scored by its best run along the line (the largest sum of
   ``min(z, cap) − κ``, a segment detector) and the best run wins.
3. **Curve (full resolution).** A strip of the frame along that line is sampled at full
   resolution; the shaft's crest in it is fitted with a quadratic n(t) (a bent needle) in
   narrowing bands, then moved up to the shallowest echo of the comb it may belong to (a
   wall's thickness and the reverberations lie deeper than the shaft's first echo).
4. **Shaft and tip (change-point).** The profile along the curve is put in units of the
   background lines 2–3.5 mm on the shallow side (its local mean and spread along the
   line); the shaft is the run maximising the log-likelihood ratio Σ (μ z − μ²/2) of
   "shaft of contrast μ" against "tissue" (:mod:`.changepoint`), μ re-estimated on the
   run, and steps 3–4 are done again on that run grown by 5 mm at both ends. The tip is
   then placed, within a millimetre of that change-point, where the
   linearised display (a 50-dB log compression is assumed: the half-amplitude point moves
   by a fifth of the speckle cell if it is 40 or 60 dB) falls half-way between the tissue
   and the shaft's last 3 mm.
5. **Found?** Only if the run is at least :data:`MIN_LENGTH_MM` long, its detection
   statistic (mean ``z`` times √(independent samples), a standard normal for tissue) is at
   least :data:`MIN_SCORE`, and it bends no more than steel can (radius ≥
   :data:`MIN_RADIUS_MM`: a capsule is rounder); otherwise ``found`` is false and no tip
   is given.

The tip's covariance is measured on the frame: along the shaft the change-point's own
spread (√26 τ / μ² samples, μ the contrast of the shaft's last 3 mm, τ the profile's
correlation time measured on the background lines), :data:`_EDGE_CELLS` of the speckle cell
for the half-level's place under an unknown compression (log 40–65 dB or a power law), and a
pixel's quantisation; across it the quadratic's prediction variance at the tip (a sandwich
estimate on the crest residuals, inflated by their correlation), :data:`_ECHO_CELLS` of the
axial speckle cell for the first echo's crest about the wall's surface, and a pixel's
quantisation. The two cell fractions were set on development frames (the benchmark's seeds 7
and 8) so that 95 % of their z² fall under 5.99; bench/imaging.py checks it on another seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy import ndimage

from ..errors import ConfigError
from .changepoint import changepoint_sd, integrated_correlation, max_sum_run

__all__ = ["NeedleDetection", "detect_needle", "CrossSection", "detect_cross_section", "MIN_SCORE",
           "MIN_RADIUS_MM", "MIN_LENGTH_MM", "MIN_SPOT_CNR", "MAX_ANGLE_DEG", "COARSE_MM", "CREST_Z"]

#: Shortest shaft that counts as a needle, mm.
MIN_LENGTH_MM = 5.0
#: Smallest detection statistic of a shaft: its mean contrast in background standard deviations
#: times the square root of its number of independent samples. For one line and run in tissue it is a
#: standard normal; the largest over the search of a needle-free frame (its lines and runs, a capsule's
#: arcs) is far larger: this bound was set on needle-free frames, which reach it about once in a hundred.
MIN_SCORE = 20.0
#: Smallest radius of curvature of a needle's shaft, mm (18-G steel in tissue bends with metres; a
#: capsule or vessel wall with tens of millimetres).
MIN_RADIUS_MM = 150.0
#: Largest angle between the shaft and the probe axis (the image's columns) searched, degrees.
MAX_ANGLE_DEG = 30.0
#: Pixel size of the coarse frame the line is searched on, mm.
COARSE_MM = 0.5
#: Smallest z (background standard deviations) of a crest that votes for a line.
CREST_Z = 2.5
_Z_CAP = 6.0  # a crest votes, and a coarse run gains, at most this z
_KAPPA = 1.5  # the coarse run's cost per sample (the max of three speckle z is ~0.85 on average)
_N_PEAKS = 15
_ASSUMED_DYNAMIC_RANGE_DB = 50.0
_EDGE_CELLS = 0.4  # sd of the tip's half-level place from the unknown compression, in speckle cells
_ECHO_CELLS = 0.5  # sd of the first echo's crest about the wall's surface, in axial speckle cells
_SHALLOW_MM = (2.0, 2.5, 3.0, 3.5)  # background lines above the shaft
_DEEP_MM = (-4.0, -4.5, -5.0)  # ... or, near the top of the frame, below its reverberations
_STRIP_MM = (-8.5, 5.5)  # the full-resolution strip across the line: shallow, deep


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
        The shaft's contrast-to-noise ratio: its mean in background standard deviations (of the
        best line, found or not).
    length_mm : float
        Length of the visible shaft, mm.
    reason : str
        Why no needle was found ("" when found).
    curve : ndarray, shape (3,) or None
        Quadratic n(t) = c0 + c1 t + c2 t² across the fitted line, pixels (see ``frame``).
    frame : ndarray, shape (3, 2) or None
        Origin, unit along-line and unit normal of the curve's (t, n) in (column, row) pixels.
    score : float
        The detection statistic (see :data:`MIN_SCORE`), 0 if no line was scored.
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
    score: float = 0.0

    def to_dict(self) -> dict:
        """JSON-ready form (``trusbot detect-needle --json``)."""
        def lst(a):
            return None if a is None else np.asarray(a).tolist()
        return {"found": self.found, "tip_mm": lst(self.tip_mm), "direction": lst(self.direction),
                "entry_mm": lst(self.entry_mm), "covariance_mm2": lst(self.covariance_mm2),
                "confidence": self.confidence, "cnr": self.cnr, "length_mm": self.length_mm,
                "reason": self.reason, "score": self.score}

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


def _not_found(reason: str, cnr: float = 0.0, length: float = 0.0, score: float = 0.0) -> NeedleDetection:
    return NeedleDetection(False, None, None, None, None, 0.0, cnr, length, reason, score=score)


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



def detect_needle(image, pixel_mm: float, direction: Literal["right", "left"] = "right") -> NeedleDetection:
    """Find the needle's shaft and tip in a sagittal frame.

    Parameters
    ----------
    image : array_like, shape (rows, cols)
        Grey frame (any real dtype; RGB is averaged), rows = depth, columns along the probe axis.
    pixel_mm : float
        Pixel size, mm (both axes), 0.01–2.
    direction : {"right", "left"}
        The needle advances towards increasing (``right``) or decreasing column.

    Returns
    -------
    NeedleDetection
        Deterministic for a frame.

    Raises
    ------
    ConfigError
        Not a 2-D real image, non-finite pixels, a frame under 32 × 32, a pixel size outside
        0.01–2 mm, or an unknown direction.
    """
    img = _check(image, pixel_mm, direction)
    if direction == "right":
        return _detect_right(img, float(pixel_mm))
    return _mirrored(_detect_right(img[:, ::-1], float(pixel_mm)), img.shape[1], float(pixel_mm))


def _mirrored(d: NeedleDetection, width: int, S: float) -> NeedleDetection:
    """A detection in the left-right mirror image (column c ↔ width − 1 − c)."""
    if not d.found:
        return d
    flip = np.array([-1.0, 1.0])

    def point(p):
        return None if p is None else np.array([(width - 1) * S - p[0], p[1]])
    cov = None if d.covariance_mm2 is None else d.covariance_mm2 * np.outer(flip, flip)
    frame = None
    if d.frame is not None:
        frame = np.array([[width - 1 - d.frame[0, 0], d.frame[0, 1]], d.frame[1] * flip, d.frame[2] * flip])
    return NeedleDetection(True, point(d.tip_mm), None if d.direction is None else d.direction * flip,
                           point(d.entry_mm), cov, d.confidence, d.cnr, d.length_mm, d.reason, d.curve, frame,
                           d.score)


def _speckle_units(coarse: np.ndarray, pixel: float) -> np.ndarray:
    """How far each pixel of the coarse frame stands above the tissue just shallower than it: z.

    The reference is the mean of the pixels 1–3 mm above (a specular line is brighter than
    the tissue the pulse crossed before it; what lies below, reverberations and shadow, is
    not used), the unit the speckle's robust spread at that depth (time-gain compensation and
    compression act by depth), so z is near 0 with a spread of 1 in any speckle.
    """
    k1, k2 = max(int(round(1.0 / pixel)), 1), max(int(round(3.0 / pixel)), 2)
    padded = np.pad(coarse, ((k2, 0), (0, 0)), mode="reflect")
    cs = np.concatenate([np.zeros((1, coarse.shape[1])), np.cumsum(padded, axis=0)])
    i = np.arange(coarse.shape[0]) + k2  # row i of the frame is row i + k2 of padded
    above = (cs[i - k1 + 1] - cs[i - k2]) / (k2 - k1 + 1)
    above = ndimage.uniform_filter1d(above, 3, axis=1, mode="nearest")
    r = coarse - above
    sub = r[:, ::2]  # the robust spread per depth, on every other column
    s_row = 1.4826 * np.median(np.abs(sub - np.median(sub, axis=1, keepdims=True)), axis=1)
    s_row = ndimage.uniform_filter1d(s_row, max(int(round(5.0 / pixel)), 1), mode="nearest")
    s_glob = max(float(np.median(s_row)), 1e-6)
    z = r / np.maximum(s_row, 0.2 * s_glob)[:, None]
    # averaged over 2 mm along the columns (a shaft within MAX_ANGLE_DEG of them is long; a speckle cell
    # is not) and put back in units of its own spread at each depth
    zs = ndimage.uniform_filter1d(z, max(int(round(2.0 / pixel)), 1), axis=1, mode="nearest")
    sub = zs[:, ::2]
    s_row = ndimage.uniform_filter1d(1.4826 * np.median(np.abs(sub - np.median(sub, axis=1, keepdims=True)), axis=1),
                                     max(int(round(5.0 / pixel)), 1), mode="nearest")
    return zs / np.maximum(s_row, 0.2 * max(float(np.median(s_row)), 1e-6))[:, None]


def _hough_lines(z: np.ndarray) -> list[tuple[float, float, int, int, float]]:
    """Candidate lines of the coarse z frame: (θ, ρ, first col, last col, run score), best first.

    A line is row = (ρ + col sin θ) / cos θ in coarse pixels.
    """
    hc, wc = z.shape
    inner = z[1:-1]
    crest = (inner > z[:-2]) & (inner >= z[2:])  # a saturated band's top counts
    # a crest votes if it stands CREST_Z above the tissue above it, or is one of its column's two highest
    # (a shaft in bright haze or saturation stands out of its column, not always by CREST_Z)
    zc = np.where(crest, inner, -np.inf)
    zc[np.argmax(zc, axis=0), np.arange(wc)] = np.inf  # the highest of each column...
    top2 = np.max(np.where(np.isinf(zc) & (zc > 0), -np.inf, zc), axis=0)  # ... and its second
    rr, cc = np.nonzero(crest & ((inner > CREST_Z) | ((inner >= top2[None, :]) & (inner > 1.0))))
    if len(rr) < 5:
        return []
    v = np.minimum(inner[rr, cc], _Z_CAP)
    if len(rr) > 2000:
        keep = np.argpartition(v, -2000)[-2000:]
        rr, cc, v = rr[keep], cc[keep], v[keep]
    rows_c = rr + 1.0
    d_theta = 1.5 / wc  # a line drifts 1.5 coarse pixels across the frame between two angles
    max_a = math.radians(MAX_ANGLE_DEG)
    theta = np.arange(-max_a, max_a + 0.5 * d_theta, d_theta)
    sin, cos = np.sin(theta), np.cos(theta)
    rho0 = -wc * math.sin(max_a) - 1.0
    n_r = int(math.ceil(hc + 2 * wc * math.sin(max_a))) + 3
    ir = np.rint(rows_c[None, :] * cos[:, None] - cc[None, :] * sin[:, None] - rho0).astype(np.int64)
    ia = np.broadcast_to(np.arange(len(theta))[:, None], ir.shape)
    acc = np.bincount((ia * n_r + ir).ravel(), np.broadcast_to(v, ir.shape).ravel(), len(theta) * n_r)
    acc = acc.reshape(len(theta), n_r)
    acc[:, 1:] += acc[:, :-1].copy()  # a line between two ρ bins
    cols = np.arange(wc)
    da = max(int(round(math.radians(2.0) / d_theta)), 1)
    out = []
    for _ in range(_N_PEAKS):
        k = int(np.argmax(acc))
        a, r = divmod(k, n_r)
        if not acc[a, r] > 0:
            break
        acc[max(a - da, 0): a + da + 1, max(r - 4, 0): r + 4] = 0.0
        rho = r + rho0 - 0.5
        rows = (rho + cols * sin[a]) / cos[a]
        ok = (rows >= 1) & (rows <= hc - 2)
        if ok.sum() < 5:
            continue
        c_in = cols[ok]
        ri = np.rint(rows[ok]).astype(np.int64)
        zl = np.max([z[ri - 1, c_in], z[ri, c_in], z[ri + 1, c_in]], axis=0)
        first, last, total = max_sum_run(np.minimum(zl, _Z_CAP) - _KAPPA)
        out.append((float(theta[a]), float(rho), int(c_in[first]), int(c_in[last]), total))
    return sorted(out, key=lambda x: -x[4])


def _nanmean(a: np.ndarray, axis: int) -> np.ndarray:
    """Mean over ``axis`` of the finite values (NaN where there are none), without a warning."""
    ok = np.isfinite(a)
    cnt = ok.sum(axis=axis)
    tot = np.where(ok, a, 0.0).sum(axis=axis)
    return np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan)


def _nan_smooth(a: np.ndarray, size: int) -> np.ndarray:
    """Running mean of ``a`` (NaN = missing) over ``size`` samples."""
    ok = np.isfinite(a)
    num = ndimage.uniform_filter1d(np.where(ok, a, 0.0), size, mode="nearest")
    den = ndimage.uniform_filter1d(ok.astype(float), size, mode="nearest")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0.2, num / np.maximum(den, 1e-12), np.nan)


def _detect_right(img: np.ndarray, S: float) -> NeedleDetection:
    h, w = img.shape
    lo, hi = (float(v) for v in np.percentile(img[::4, ::4], [1.0, 99.9]))
    if not hi > lo:
        return _not_found("the frame is uniform")
    # 1. the coarse frame in speckle units
    f = max(int(round(COARSE_MM / S)), 1)
    h_f, w_f = (h // f) * f, (w // f) * f
    coarse = img[:h_f, :w_f].reshape(h_f // f, f, w_f // f, f).mean(axis=(1, 3)) if f > 1 else img
    coarse = np.clip((coarse - lo) / (hi - lo), 0.0, 1.0)
    z = _speckle_units(coarse, S * f)
    # 2. lines
    lines = _hough_lines(z)
    if not lines:
        return _not_found("no bright crests in the frame")
    theta, rho, c_first, c_last, _ = lines[0]
    # the line in full-resolution pixels: a coarse pixel's centre is (f − 1)/2 into its block
    along = np.array([math.sin(theta), math.cos(theta)])  # (row, col)
    nrm = np.array([math.cos(theta), -math.sin(theta)])  # towards depth
    row_first = (rho + c_first * along[0]) / along[1]
    origin = np.array([row_first, c_first], float) * f + 0.5 * (f - 1)
    t_seg = np.array([0.0, (c_last - c_first) * f / along[1]])
    # 3. the strip along the line, full resolution
    step = max(1.0, 0.05 / S)  # samples every pixel (or 0.05 mm)
    t_lo, t_hi = _inside(origin, along, h, w)
    t = np.arange(t_lo, t_hi + 1e-9, step)
    n = np.arange(_STRIP_MM[0] / S, _STRIP_MM[1] / S + 1e-9, step)
    if len(t) < 10:
        return _not_found("the best line leaves the frame at once")
    rows = origin[0] + t[:, None] * along[0] + n[None, :] * nrm[0]
    cols = origin[1] + t[:, None] * along[1] + n[None, :] * nrm[1]
    strip = ndimage.map_coordinates(img, [rows, cols], order=1, mode="constant", cval=np.nan)
    strip = np.clip((strip - lo) / (hi - lo), 0.0, 1.0)
    valid = np.isfinite(strip)
    sm = (0.3 / S / step, 0.6)
    num = ndimage.gaussian_filter(np.where(valid, strip, 0.0), sm, truncate=2.5)
    den = ndimage.gaussian_filter(valid.astype(float), sm, truncate=2.5)
    with np.errstate(invalid="ignore", divide="ignore"):
        strip = np.where(valid & (den > 0.3), num / np.maximum(den, 1e-12), np.nan)
    n0 = -n[0] / step  # the strip's column of n = 0 (fractional)
    in_seg = (t >= t_seg[0] - 1e-9) & (t <= t_seg[1] + 1e-9)
    if in_seg.sum() < 5:
        in_seg = np.ones_like(in_seg)
    # 3–4 twice: the second pass fits the curve on the run found by the first, grown by 5 mm at both ends
    # (a bent or broken shaft's coarse segment may be only part of it)
    coef = np.zeros(3)
    a, b = 0, len(t) - 1
    for pass_ in range(2):
        if pass_:
            grow = 5.0 / S
            in_seg = (t >= t[a] - grow) & (t <= t[b] + grow)
        # the crest: a quadratic in narrowing bands
        med = float(np.nanmedian(strip))
        for band in (2.0, 1.2, 0.7):
            centre = np.polyval(coef[::-1], t) / step + n0
            lane = np.abs(np.arange(len(n))[None, :] - centre[:, None]) <= band / S / step
            masked = np.where(lane & np.isfinite(strip), strip, -np.inf)
            j = np.argmax(masked, axis=1)
            v = masked[np.arange(len(t)), j]
            use = in_seg & np.isfinite(v) & (v > med)
            if use.sum() < 5:
                return _not_found("too few crest samples along the best line")
            tt, nn, ww = t[use], n[j[use]], (v[use] - med) ** 2
            coef, cov_coef = _fit_curve(tt, nn, ww, 2 if (tt.max() - tt.min()) * S > 5.0 else 1)
        coef_bend = coef
        if abs(coef[2]) < 2.0 * math.sqrt(max(cov_coef[2, 2], 0.0)):  # no significant bend: a straight shaft
            coef, cov_coef = _fit_curve(tt, nn, ww, 1)
        # the shaft is the first (shallowest) echo: move the curve up to the shallowest offset (within 4 mm)
        # half-way between the tissue above and the brightest line of the comb, then to that echo's crest
        offsets = np.arange(-4.0 / S, 0.5 / S + 1e-9, 0.5 * step)
        cen = np.polyval(coef[::-1], tt) / step + n0
        t_idx = np.flatnonzero(use)
        level = _nanmean(np.array([_strip_at(strip, t_idx, cen + o / step) for o in offsets]), axis=1)
        if not np.isfinite(level).any():
            return _not_found("the best line has no samples")
        above = level[(offsets <= -3.0 / S) & np.isfinite(level)]
        tissue = float(np.median(above)) if len(above) else float(np.nanmin(level))
        level = np.where(np.isfinite(level), level, -np.inf)
        brightest = float(level.max())
        first = int(np.flatnonzero(level >= tissue + 0.5 * (brightest - tissue))[0])
        crest = first + int(np.argmax(level[first: first + int(1.0 / S / (0.5 * step)) + 1]))
        coef[0] += offsets[crest]
        # 4. profile and background along the curve
        centre = np.polyval(coef[::-1], t) / step + n0
        all_t = np.arange(len(t))
        prof = _band_max(strip, all_t, centre, step)
        side = _SHALLOW_MM if np.mean(np.isfinite(_band_max(strip, all_t, centre - _SHALLOW_MM[-1] / S / step, step))) \
            > 0.5 else _DEEP_MM
        bg = np.array([_band_max(strip, all_t, centre - o / S / step, step) for o in side])
        cell = max(int(round(5.0 / S / step)), 3)
        m_bg = _nan_smooth(_nanmean(bg, axis=0), cell)
        noise = bg - m_bg[None, :]
        s_bg = np.sqrt(_nan_smooth(_nanmean(noise ** 2, axis=0), 2 * cell))
        s_floor = 0.3 * float(np.nanmedian(s_bg)) if np.isfinite(s_bg).any() else np.nan
        if not s_floor > 0:
            return _not_found("no tissue beside the best line to compare it with")
        s_bg = np.maximum(np.where(np.isfinite(s_bg), s_bg, s_floor / 0.3), s_floor)
        zp = (prof - m_bg) / s_bg
        ok = np.isfinite(zp)
        if ok.sum() < 10:
            return _not_found("the best line has too few samples beside tissue")
        # the profile's own correlation time, on the background lines (all sampled as the profile is)
        zn = noise / s_bg[None, :]
        good = np.all(np.isfinite(zn), axis=0)
        tau = integrated_correlation(zn[:, good], int(round(3.0 / S / step))) if good.sum() > 20 else 1.0
        # the change-points: the run maximising Σ (μ z − μ²/2), μ re-estimated on it
        zq = np.where(ok, zp, 0.0)
        seg = in_seg & ok
        mu = max(float(np.median(zq[seg])) if seg.any() else 2.0, 1.0)
        for _ in range(4):
            a, b, _ = max_sum_run(mu * np.minimum(zq, 2.0 * mu) - 0.5 * mu * mu)
            mu = max(float(np.mean(np.minimum(zq[a: b + 1], 2.0 * mu))), 0.5)
    length_mm = float((t[b] - t[a]) * S)
    cnr = float(np.mean(zq[a: b + 1]))
    score = cnr * math.sqrt((b - a + 1) / tau)
    # the bend of the quadratic (fitted whether or not it is significant: a capsule's arc is short and faint)
    radius_mm = math.inf if abs(coef_bend[2]) < 1e-12 else S / (2.0 * abs(coef_bend[2]))
    if length_mm < MIN_LENGTH_MM:
        return _not_found(f"the brightest line is {length_mm:.1f} mm long (need {MIN_LENGTH_MM} mm)", cnr, length_mm,
                          score)
    if score < MIN_SCORE:
        return _not_found(f"the brightest line, {cnr:.2f} background sd over {length_mm:.1f} mm, scores "
                          f"{score:.1f} (need {MIN_SCORE})", cnr, length_mm, score)
    if radius_mm < MIN_RADIUS_MM:
        return _not_found(f"the brightest line bends with a radius of {radius_mm:.0f} mm (a steel needle: at least "
                          f"{MIN_RADIUS_MM:.0f} mm): a tissue boundary", cnr, length_mm, score)
    # the tip: the half-amplitude crossing of the linearised display, within a millimetre of the change-point
    scale = _ASSUMED_DYNAMIC_RANGE_DB / 20.0 * math.log(10.0)
    lin = np.exp(scale * np.where(ok, prof - m_bg, 0.0))
    back = max(int(round(3.0 / S / step)), 2)
    top = float(np.median(lin[max(b - back, a): b + 1]))
    half = 1.0 + 0.5 * (top - 1.0)
    reach = max(int(round(1.0 / S / step)), 1)
    j = b
    while j + 1 < len(t) and j + 1 <= b + reach and lin[j + 1] > half:
        j += 1
    while j > a and j >= b - reach and lin[j] <= half:
        j -= 1
    frac = 0.5 if j + 1 >= len(t) or lin[j] == lin[j + 1] else \
        float(np.clip((lin[j] - half) / (lin[j] - lin[j + 1]), 0.0, 1.0))
    tip_t = t[j] + step * frac if j + 1 < len(t) else t[j]

    def point(tv: float) -> np.ndarray:
        rc = origin + tv * along + np.polyval(coef[::-1], tv) * nrm
        return np.array([rc[1], rc[0]])  # (column, row) pixels

    slope = coef[1] + 2 * coef[2] * tip_t
    tangent_rc = along + slope * nrm
    tangent_rc /= np.linalg.norm(tangent_rc)
    tangent = np.array([tangent_rc[1], tangent_rc[0]])
    # 5. covariance: along from the change-point's spread, across from the fit at the tip
    cell_mm = tau * step * S  # the speckle cell along the line, as the profile sees it
    q = S / math.sqrt(12.0)
    tip_contrast = max(float(np.mean(zq[max(b - back, a): b + 1])), 0.5)  # the shaft's last 3 mm
    sd_cp = changepoint_sd(tip_contrast, tau) * step * S
    sd_along = math.sqrt(sd_cp ** 2 + (_EDGE_CELLS * cell_mm) ** 2 + q ** 2)
    g = np.array([1.0, tip_t, tip_t * tip_t])
    var_fit = float(g @ cov_coef @ g) * tau  # px²
    axial = _axial_cell(strip, all_t[good] if good.any() else all_t, centre, side, S, step)
    sd_across = math.sqrt(var_fit * S * S + (_ECHO_CELLS * axial) ** 2 + q ** 2)
    nn_ = np.array([-tangent[1], tangent[0]])
    cov = sd_along ** 2 * np.outer(tangent, tangent) + sd_across ** 2 * np.outer(nn_, nn_)
    confidence = float(1.0 - math.exp(-((score / MIN_SCORE) ** 2)))
    return NeedleDetection(True, point(tip_t) * S, tangent, point(t[a]) * S, cov, confidence, cnr, length_mm,
                           "", coef, np.array([[origin[1], origin[0]], [along[1], along[0]], [nrm[1], nrm[0]]]),
                           score)


def _fit_curve(t: np.ndarray, n: np.ndarray, w: np.ndarray, deg: int) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least-squares polynomial n(t) of degree ``deg`` ≤ 2 and its sandwich covariance.

    Returns the coefficients (c0, c1, c2) (zeros above ``deg``) and their (3, 3) covariance for
    independent residuals (px², px, ...): (XᵀWX)⁻¹ Xᵀ W diag(r²) W X (XᵀWX)⁻¹ with W = w / Σw.
    """
    X = np.vander(t, deg + 1, increasing=True)
    W = w / w.sum()
    XtWX = X.T @ (W[:, None] * X)
    fit = np.linalg.lstsq(XtWX, X.T @ (W * n), rcond=None)[0]
    r = n - X @ fit
    inv = np.linalg.pinv(XtWX)
    cov = inv @ (X.T @ ((W * W * r * r)[:, None] * X)) @ inv
    coef, out = np.zeros(3), np.zeros((3, 3))
    coef[: deg + 1] = fit
    out[: deg + 1, : deg + 1] = cov
    return coef, out


def _inside(origin: np.ndarray, along: np.ndarray, h: int, w: int) -> tuple[float, float]:
    """The range of t for which origin + t·along lies in the frame (rows 0..h−1, columns 0..w−1)."""
    lo, hi = -math.inf, math.inf
    for k, size in ((0, h), (1, w)):
        if abs(along[k]) < 1e-12:
            continue
        a, b = (0.0 - origin[k]) / along[k], (size - 1.0 - origin[k]) / along[k]
        lo, hi = max(lo, min(a, b)), min(hi, max(a, b))
    return lo, hi


def _strip_at(strip: np.ndarray, t_idx: np.ndarray, col: np.ndarray) -> np.ndarray:
    """The strip at rows ``t_idx`` and fractional columns ``col`` (linear; NaN outside)."""
    c0 = np.floor(col).astype(np.int64)
    fr = col - c0
    ok = (c0 >= 0) & (c0 + 1 < strip.shape[1])
    c0 = np.clip(c0, 0, strip.shape[1] - 2)
    v = strip[t_idx, c0] * (1 - fr) + strip[t_idx, c0 + 1] * fr
    return np.where(ok, v, np.nan)


def _band_max(strip: np.ndarray, t_idx: np.ndarray, col: np.ndarray, step: float) -> np.ndarray:
    """The brightest of the strip within ±1 sample of ``col`` at each row: a 3-sample band across."""
    return np.max([_strip_at(strip, t_idx, col + o) for o in (-1.0, 0.0, 1.0)], axis=0)


def _axial_cell(strip: np.ndarray, t_idx: np.ndarray, centre: np.ndarray, side, S: float, step: float) -> float:
    """The speckle cell across the line (the axial pulse's length as the strip shows it), mm."""
    span = np.arange(-1.0 / S, 1.0 / S + 1e-9, step) / step
    o = -float(np.mean(side)) / S / step
    block = np.array([_strip_at(strip, t_idx, centre[t_idx] + o + s) for s in span]).T  # (t, across)
    block = block[np.all(np.isfinite(block), axis=1)]
    if len(block) < 10:
        return 4.0 * S
    return integrated_correlation(block, len(span) // 2) * step * S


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
