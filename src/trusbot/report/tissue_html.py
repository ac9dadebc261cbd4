"""The report's "in tissue" section: open loop against closed loop, frames, the GIF."""

from __future__ import annotations

import base64
import html
from pathlib import Path

__all__ = ["tissue_section"]


def _embed(out_dir: Path, name: str, caption: str) -> str:
    path = out_dir / name
    if not path.exists():
        return ""
    mime = "image/gif" if name.endswith(".gif") else "image/png"
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (f"<figure><img alt='{html.escape(name)}' src='data:{mime};base64,{data}'>"
            f"<figcaption><b>{html.escape(name)}</b> — {caption}</figcaption></figure>")


def tissue_section(r: dict, out_dir: Path) -> str:
    """HTML of the section for ``r["tissue"]`` (:func:`trusbot.report.tissue.tissue_experiment`); "" without it."""
    t = r.get("tissue")
    if not t:
        return ""
    out_dir = Path(out_dir)
    rg = t["ranges"]
    rows = "".join(
        f"<tr><td>{x['seed']}</td><td>{x['radius_of_curvature_m']:.2f}</td><td>{x['gland_shift_mm']:.2f}</td>"
        f"<td>{x['open_error_mm']:.2f}</td><td>{x['closed_error_mm']:.2f}</td><td>{x['measured_error_mm']:.2f}</td>"
        f"<td>{x['radius_95_mm']:.2f}</td><td>{x['passes']}</td><td>{x['steps_seen_sagittal']}/{x['steps']}</td>"
        f"<td>{x['steps_seen_transverse']}</td>"
        f"<td>{x['sagittal_missed'] + x['transverse_missed'] + x['rejected']}</td><td>{x['moves']}</td></tr>"
        for x in t["targets"])
    said = "".join(f"<li>seed {x['seed']}: {html.escape(m)}</li>" for x in t["targets"] for m in x["misses"])
    f = t["frame"]
    return (
        "<h2>In tissue: the needle in the image, open loop and closed loop</h2>"
        "<p>A bevel-tipped 18-G needle in tissue follows Webster et al.'s (2006) nonholonomic model: "
        "arcs of curvature κ towards the bevel, which the needle driver's rotation turns; the gland "
        "moves along the needle as it goes in (trusbot.twin.tissue). Each target below has its own "
        f"tissue drawn from the ranges: radius of curvature {rg['radius_of_curvature_m'][0]:.1f}–"
        f"{rg['radius_of_curvature_m'][1]:.1f} m (our estimate from measured deflections of 18-G biopsy "
        f"needles), gland displacement {rg['gland_shift_mm'][0]:g}–{rg['gland_shift_mm'][1]:g} mm (our "
        "estimate), on a <i>paper</i> twin planning with its true parameter errors (so the calibration's "
        "residual is not in these numbers; the unmodelled sag and backlash are). <b>Open loop</b>: the "
        "plan executed at once. <b>Closed loop</b> (trusbot.closed_loop): steps of 5 mm; after each a "
        f"sagittal and a transverse B-mode frame ({f['rows']} × {f['cols']} pixels of {f['pixel_mm']} mm) "
        "are detected, a Kalman filter of the tip, its heading and the tissue's curvature (its prior the "
        "plan's tip-error budget and the curvature's range) takes the detections with the detector's own "
        "covariance, a second one follows the target as the gland moves, the bevel is duty-cycled towards "
        "the target, and where the predicted final miss exceeds the goal, the needle is retracted (first, "
        "always) and re-inserted with the aim corrected by the offset that persists from one positioner "
        "move to the next. A detection that fails or lies beyond the filter's gate is not used, and said "
        "(listed below the table). The probe does not "
        "move while the needle is in (DESIGN §9): it is turned onto the needle's plane with the needle "
        "out, and the transverse plane is set 25 mm short of the target so that the needle crosses it "
        "with depth left. Every move passed <code>check_move</code>. The error is the twin's truth (true "
        "tip − true target); the loop's own measurement and its 95 % radius stand beside it. "
        "bench/tissue.py runs 200 targets (bench/RESULTS.md).</p>"
        "<table><tr><th>seed</th><th>radius of curvature (m)</th><th>gland shift (mm)</th>"
        "<th>open-loop error (mm)</th><th>closed-loop error (mm)</th><th>measured in the image (mm)</th>"
        "<th>95 % radius (mm)</th><th>insertions</th><th>sagittal detections</th>"
        "<th>transverse detections</th><th>detections failed (said)</th><th>moves</th></tr>" + rows + "</table>"
        + (f"<p>Detections not used:</p><ul>{said}</ul>" if said else "<p>Every expected detection was made.</p>")
        + f"<p>Median tip error: open loop {t['open_median_mm']:.2f} mm, closed loop "
        f"{t['closed_median_mm']:.2f} mm.</p>"
        + _embed(out_dir, "tissue_errors.png", "tip error of each target, open loop and closed loop")
        + _embed(out_dir, "tissue_frames.png", "the last sagittal frame of each closed-loop insertion: the "
                 "detected shaft (red) and tip (yellow circle), the true tip (green cross)")
        + _embed(out_dir, "tissue_insertion.gif", "one closed-loop insertion, its sagittal frames step by step "
                 "with the detection drawn"))
