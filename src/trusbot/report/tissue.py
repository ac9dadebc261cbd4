"""The demo's "in tissue" experiment: open loop against closed loop, its figures and its GIF.

A few targets, each with a tissue drawn from :mod:`trusbot.twin.tissue`'s ranges, run both
ways on the same ``paper`` twin (:func:`~trusbot.twin.tissue_study.tissue_trial`); the
frames are smaller than the study's (320 × 320 pixels of 0.32 mm) so that the demo stays
quick (:func:`tissue_experiment`). :func:`write_tissue_figures` writes ``tissue_errors.png``
(the tip errors both ways), ``tissue_frames.png`` (the last sagittal frame of each closed-loop
insertion, the detected shaft and tip drawn, the true tip marked) and ``tissue_insertion.gif``
(one closed-loop insertion, frame by frame).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..closed_loop import ClosedLoopOptions
from ..imaging.detect import NeedleDetection
from ..imaging.planes import ImagePlane, project_to_plane
from ..io.atomic import write_bytes_atomic
from ..randomness import RNGLike, seed_from
from ..twin.tissue import CURVATURE_RANGE_PER_MM, GLAND_LENGTH_RANGE_MM, GLAND_SHIFT_RANGE_MM
from ..twin.tissue_study import tissue_trial

__all__ = ["TissueResult", "tissue_experiment", "write_tissue_figures", "TISSUE_FILES", "DEMO_OPTIONS"]

#: What :func:`write_tissue_figures` writes.
TISSUE_FILES = ("tissue_errors.png", "tissue_frames.png", "tissue_insertion.gif")
#: The demo's loop: the study's, with 320 × 320 frames of 0.32 mm (the same 102-mm field).
DEMO_OPTIONS = ClosedLoopOptions(transverse_lead_mm=25.0, sagittal=ImagePlane("sagittal", 320, 320, 0.32),
                                 transverse=ImagePlane("transverse", 320, 320, 0.32, lateral0_mm=-51.2))


@dataclass(frozen=True)
class TissueResult:
    """The targets run both ways, and what their figures are drawn from.

    Attributes
    ----------
    summary : dict
        The results.json section: per target its tissue and both tip errors (mm), the medians
        (mm), the tissue ranges and the frame size.
    finals : list of tuple
        Per target the last closed-loop step and its twin needle (the last frame, its detection and
        the true tip: ``tissue_frames.png``).
    gif_steps : list
        The first target's closed-loop steps (``tissue_insertion.gif``).
    """

    summary: dict
    finals: list = field(default_factory=list)
    gif_steps: list = field(default_factory=list)


def tissue_experiment(*, rng: RNGLike = 0, n_targets: int = 4) -> TissueResult:
    """Run ``n_targets`` targets open and closed loop on the ``paper`` twin; no file is written.

    Parameters
    ----------
    rng : int, numpy.random.Generator or None
        One seed; target k's tissue and twin are seeded ``1000 (seed mod 10⁶ + 1) + k``.
    n_targets : int
        Targets, each run both ways.

    Returns
    -------
    TissueResult
    """
    rows, finals, gif_steps = [], [], None
    base = seed_from(rng)
    for k in range(n_targets):
        seed = 1000 * (base % 1_000_000 + 1) + k
        o = tissue_trial(seed, closed=False, options=DEMO_OPTIONS)
        c = tissue_trial(seed, closed=True, keep_frames=True, options=DEMO_OPTIONS)
        r = c["result"]
        t = c["tissue"]
        rows.append({"seed": seed, "radius_of_curvature_m": 1e-3 / t.curvature_per_mm,
                     "gland_shift_mm": t.gland_shift_mm, "open_error_mm": o["error_mm"],
                     "closed_error_mm": c["error_mm"], **r.to_dict()})
        finals.append((r.steps[-1], c["needle"]))
        if gif_steps is None:
            gif_steps = r.steps
    o_err = np.array([x["open_error_mm"] for x in rows])
    c_err = np.array([x["closed_error_mm"] for x in rows])
    summary = {
        "targets": rows, "open_median_mm": float(np.median(o_err)), "closed_median_mm": float(np.median(c_err)),
        "ranges": {"radius_of_curvature_m": [1e-3 / CURVATURE_RANGE_PER_MM[1], 1e-3 / CURVATURE_RANGE_PER_MM[0]],
                   "gland_shift_mm": list(GLAND_SHIFT_RANGE_MM), "gland_length_mm": list(GLAND_LENGTH_RANGE_MM)},
        "frame": {"rows": DEMO_OPTIONS.sagittal.rows, "cols": DEMO_OPTIONS.sagittal.cols,
                  "pixel_mm": DEMO_OPTIONS.sagittal.pixel_mm},
        "files": list(TISSUE_FILES)}
    return TissueResult(summary, finals, list(gif_steps or []))


def write_tissue_figures(result: TissueResult, out: Path) -> None:
    """Write :data:`TISSUE_FILES` of ``result`` into the folder ``out`` (each atomically)."""
    out = Path(out)
    _errors_figure(result.summary["targets"], out / "tissue_errors.png")
    _frames_figure(result.finals, out / "tissue_frames.png")
    _gif(result.gif_steps, out / "tissue_insertion.gif")


def _errors_figure(rows: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..viz.output import save_figure
    fig, ax = plt.subplots(figsize=(5.0, 3.2))
    o = [x["open_error_mm"] for x in rows]
    c = [x["closed_error_mm"] for x in rows]
    for a, b in zip(o, c):
        ax.plot([0, 1], [a, b], color="0.7", lw=0.8, zorder=1)
    ax.scatter(np.zeros(len(o)), o, color="tab:red", label="open loop", zorder=2)
    ax.scatter(np.ones(len(c)), c, color="tab:green", label="closed loop", zorder=2)
    ax.set_xticks([0, 1], ["open loop", "closed loop"])
    ax.set_xlim(-0.5, 1.5)
    ax.set_ylabel("tip error (true tip − true target), mm")
    ax.set_ylim(bottom=0)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def _overlay(frame: np.ndarray, detection, pixel_mm: float, true_rc: tuple[float, float] | None):
    """An RGB image of the frame with the detected shaft (red), its tip (yellow) and the true tip (green)."""
    from PIL import Image, ImageDraw

    im = Image.fromarray(frame).convert("RGB")
    draw = ImageDraw.Draw(im)
    if isinstance(detection, NeedleDetection) and detection.found and detection.tip_mm is not None:
        pts = detection.curve_points_mm(pixel_mm, 40) / pixel_mm
        draw.line([tuple(p) for p in pts], fill=(255, 40, 40), width=1)
        x, y = detection.tip_mm / pixel_mm
        draw.ellipse([x - 4, y - 4, x + 4, y + 4], outline=(255, 230, 0))
    if true_rc is not None:
        r, c = true_rc
        draw.line([c - 5, r, c + 5, r], fill=(40, 255, 40))
        draw.line([c, r - 5, c, r + 5], fill=(40, 255, 40))
    return im


def _frames_figure(finals, path: Path) -> None:
    from io import BytesIO

    from PIL import Image
    tiles = []
    for step, needle in finals:
        if step.frame is None:
            continue
        q = step.joints
        robot = needle.robot
        r, c, _ = project_to_plane(needle.true_tip(), DEMO_OPTIONS.sagittal, q[0], q[1], robot.geometry.probe,
                                   robot.true_calibration.probe)
        tiles.append(_overlay(step.frame, step.detection, DEMO_OPTIONS.sagittal.pixel_mm, (float(r), float(c))))
    if not tiles:
        return
    w, h = tiles[0].size
    sheet = Image.new("RGB", (w * len(tiles), h))
    for i, t in enumerate(tiles):
        sheet.paste(t, (i * w, 0))
    buf = BytesIO()
    sheet.save(buf, format="PNG")
    write_bytes_atomic(path, buf.getvalue())


def _gif(steps, path: Path) -> None:
    from io import BytesIO

    from PIL import Image
    pixel = DEMO_OPTIONS.sagittal.pixel_mm
    frames = [_overlay(s.frame, s.detection, pixel, None).convert("P", palette=Image.Palette.ADAPTIVE)
              for s in steps if s.frame is not None]
    if not frames:
        frames = [Image.new("P", (DEMO_OPTIONS.sagittal.cols, DEMO_OPTIONS.sagittal.rows))]
    buf = BytesIO()
    frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:], duration=350, loop=0)
    write_bytes_atomic(path, buf.getvalue())
