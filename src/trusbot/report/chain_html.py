"""The report's whole-chain section: registration, predicted against actual tip error, radius map."""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

__all__ = ["chain_figure", "chain_section"]


def chain_figure(chain: dict, path: str | Path) -> Path:
    """Left: predicted 95 % radius over the insertion plane; right: predicted against actual error."""
    import matplotlib.pyplot as plt

    from .figures import legend_outside, save
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 4.6), layout="constrained")
    m = chain["radius_map"]
    R = np.array(m["radius_95_mm"], float)
    # the scale starts at zero: a scale from the map's own minimum makes a few per cent look large.
    # Filled contours over the computed points (triangulated: the disc's edge is drawn as the
    # points' hull, not in the grid's steps); the lines say the values
    X, Y = np.meshgrid(np.asarray(m["x_mm"], float), np.asarray(m["y_mm"], float))
    finite = np.isfinite(R)
    top_r = float(np.nanmax(R)) if finite.any() else 1.0
    if finite.sum() >= 3 and np.nanmax(R) > np.nanmin(R):
        x, y, v = X[finite], Y[finite], R[finite]
        im = ax0.tricontourf(x, y, v, levels=np.linspace(0.0, top_r, 41), cmap="viridis", vmin=0.0, vmax=top_r)
        lines = ax0.tricontour(x, y, v, levels=np.linspace(float(v.min()), top_r, 5), colors="white",
                               linewidths=0.6)
        ax0.clabel(lines, fmt="%.2f", fontsize=6)
    else:
        im = ax0.pcolormesh(m["x_mm"], m["y_mm"], R, shading="nearest", cmap="viridis", vmin=0.0, vmax=top_r)
    from matplotlib.ticker import MaxNLocator
    fig.colorbar(im, ax=ax0, label="predicted tip error (95 %), mm", ticks=MaxNLocator(6))
    ax0.set_aspect("equal")
    ax0.set_xlabel("x (mm)")
    ax0.set_ylabel("y (mm)")
    ax0.set_title(f"vertical needle to z = {m['z_mm']:g} mm")
    top = 1.0
    for rows, kind, mark in ((chain["targets"], "registered 3-D image", "o"),
                             (chain.get("plane_targets", []), "sagittal image (probe)", "s")):
        pred = np.array([t["predicted_95_mm"] for t in rows])
        act = np.array([t["actual_error_mm"] for t in rows])
        inside = np.array([t["inside_95"] for t in rows], bool)
        if not rows:
            continue
        if inside.any():
            ax1.scatter(pred[inside], act[inside], c="tab:green", marker=mark,
                        label=f"{kind}: inside the 95 % ellipsoid ({int(inside.sum())})")
        if (~inside).any():
            ax1.scatter(pred[~inside], act[~inside], c="tab:red", marker="x" if mark == "o" else "+",
                        label=f"{kind}: outside ({int((~inside).sum())})")
        top = max(top, float(pred.max()), float(act.max()))
    top *= 1.1
    ax1.plot([0, top], [0, top], "k--", lw=0.8, label="actual = predicted radius")
    ax1.set_xlim(0, top)
    ax1.set_ylim(0, top)
    ax1.set_xlabel("predicted 95 % radius (mm)")
    ax1.set_ylabel("actual |tip − true target| on the twin (mm)")
    legend_outside(fig, ax1, ncol=2)
    return save(fig, path)


def chain_section(r: dict, figure: str | None) -> str:
    """HTML of the section (``figure``: the already-embedded ``<figure>`` markup, or None)."""
    c = r.get("chain")
    if not c:
        return ""
    reg = c["registration"]
    n = len(c["targets"])
    inside = sum(t["inside_95"] for t in c["targets"])
    med_pred = float(np.median([t["predicted_95_mm"] for t in c["targets"]])) if n else float("nan")
    med_act = float(np.median([t["actual_error_mm"] for t in c["targets"]])) if n else float("nan")
    bad = reg["outlier_lines"]
    checks = ("every fiducial fits its leave-one-out check" if not bad
              else f"<span class='bad'>fiducials on lines {', '.join(map(str, bad))} do not fit</span>")
    notes = "".join(f"<li>{html.escape(a)}</li>" for a in c["assumptions"]) or "<li>none: the MAP " \
        "calibration file carries every covariance and residual σ</li>"
    return (
        "<h2>10. The whole chain: registration and the tip-error budget</h2>"
        f"<p>The needle tip was put at {reg['n_fiducials']} points and seen in the twin's TRUS image, whose true "
        f"pose is off its design; the closed-form rigid fit gives FRE {reg['fre_mm']:.3f} mm, a predicted TRE at "
        f"the fiducials' centroid of {reg['predicted_tre_at_centroid_mm']:.3f} mm (FLE {reg['fle_mm']:.3f} mm, "
        f"{html.escape(reg['sigma_source'])}); its translation is {reg['translation_error_found_mm']:.3f} mm from "
        f"the true one; {checks}.</p>"
        f"<p>Then {n} targets were picked in the image, planned with the MAP calibration and that registration, "
        "their 95 % tip error predicted by first-order propagation (parameter covariance, pose scatter, encoders, "
        "registration TRE), then driven on the twin: the true tip lay inside the predicted 95 % ellipsoid for "
        f"<b>{inside} of {n}</b> (median predicted radius {med_pred:.3f} mm, median actual error "
        f"{med_act:.3f} mm). The coverage over many twin robots is measured in "
        "<code>bench/uncertainty.py</code> (bench/RESULTS.md). Over the insertion plane the predicted 95 % radius "
        f"has median {c['radius_map']['median_radius_95_mm']:.3f} mm and maximum "
        f"{c['radius_map']['max_radius_95_mm']:.3f} mm.</p>"
        + _plane_paragraph(c)
        + _contributions_table(c)
        + f"<p>Assumed by the budget:</p><ul>{notes}</ul>"
        + (figure or ""))


_ORIGIN = {"covariance": "its MAP covariance", "std": "its standard deviations",
           "tolerances": "<span class='bad'>not calibrated: its manufacturing tolerances</span>",
           "given": "given"}


def _plane_paragraph(c: dict) -> str:
    rows = c.get("plane_targets") or []
    if not rows:
        return ""
    n = len(rows)
    inside = sum(t["inside_95"] for t in rows)
    med_pred = float(np.median([t["predicted_95_mm"] for t in rows]))
    med_act = float(np.median([t["actual_error_mm"] for t in rows]))
    origin = c.get("sources", {}).get("sagittal_image", {})
    probe, needle = _origin(origin.get("probe", "")), _origin(origin.get("needle", ""))
    return (f"<p>Then {n} targets were picked in the probe's sagittal image instead: the probe turned and moved "
            "to show each, the lesion is where the twin's true probe puts the image point, the plan maps it "
            f"with the calibrated probe (probe manipulator: {probe}; needle driver: {needle}) and no "
            "registration is involved. The true tip lay inside the predicted 95 % ellipsoid for "
            f"<b>{inside} of {n}</b> (median predicted radius {med_pred:.3f} mm, median actual error "
            f"{med_act:.3f} mm).</p>")


def _contributions_table(c: dict) -> str:
    reg, plane = c.get("contributions_median_95_mm", {}), c.get("plane_contributions_median_95_mm", {})
    names = sorted(set(reg) | set(plane))
    if not names:
        return ""
    rows = "".join(f"<tr><td class='l'>{html.escape(k)}</td><td>{_mm(reg.get(k))}</td><td>{_mm(plane.get(k))}</td></tr>"
                   for k in names)
    return ("<p>Each source alone (median over the targets of its own 95 % radius, mm):</p><table><tr>"
            "<th class='l'>source</th><th>registered 3-D image</th><th>sagittal image</th></tr>" + rows + "</table>")


def _mm(v) -> str:
    return "—" if v is None else f"{v:.3f}"


def _origin(text: str) -> str:
    """How a part's covariance was obtained, in words (``covariance, widened to …`` keeps its tail)."""
    head, _, tail = text.partition(", ")
    return _ORIGIN.get(head, html.escape(head) or "—") + (f", {html.escape(tail)}" if tail else "")
