"""The figures of the report (matplotlib, Agg backend, PNG files)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ..io.atomic import atomic_writer
from ..io.outputs import check_output
from ..workspace import WorkspaceReport

if TYPE_CHECKING:  # pragma: no cover
    from ..calibration.informative import InformativeValues

__all__ = ["FIGURE_SUFFIXES", "check_figure_path", "save", "workspace_figure", "informative_figure",
           "verification_figure", "targeting_figure", "methods_figure"]

#: File name endings a figure may have: the formats matplotlib writes by itself (``.png``,
#: ``.pdf``, ``.svg``, ...), without ``.pgf`` (needs LaTeX) and the raw pixel dumps.
FIGURE_SUFFIXES = frozenset(
    "." + ext for ext in matplotlib.backend_bases.FigureCanvasBase.get_supported_filetypes()
    if ext not in ("pgf", "raw", "rgba"))


def check_figure_path(path: str | Path, *, label: str = "--figure") -> Path:
    """Check before any work that a figure can be written to ``path``; returns the file replaced.

    Raises
    ------
    OutputFileError
        The name does not end in one of :data:`FIGURE_SUFFIXES`, or its folder is
        missing or not writable (see :func:`trusbot.io.outputs.check_output`).
    """
    return check_output(path, label=label, suffixes=FIGURE_SUFFIXES)


#: Resolution of every figure file (dots per inch): sharp on a high-density screen at full width.
DPI = 200


def legend_outside(fig, axes, *, ncol: int = 3):
    """One legend for the figure, below its panels: never over the data.

    The entries of every panel in ``axes``, each label once (needs ``constrained_layout``).
    """
    seen: dict[str, object] = {}
    for ax in np.atleast_1d(axes):
        for handle, label in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(label, handle)
    return fig.legend(list(seen.values()), list(seen), loc="outside lower center", ncol=ncol, fontsize=7.5,
                      frameon=False)


def save(fig, path: str | Path) -> Path:
    """Save and close a figure atomically; returns the path.

    The figure is drawn into a temporary file in the same folder that then replaces
    ``path`` (:func:`trusbot.io.atomic.atomic_writer`): an existing figure is never
    left truncated, even if the process is killed while drawing.

    Raises
    ------
    OutputFileError
        As :func:`check_figure_path`, or the file cannot be written.
    """
    path = Path(path)
    try:
        check_figure_path(path, label="figure")
        with atomic_writer(path) as handle:
            fig.savefig(handle, format=path.suffix[1:].lower(), dpi=DPI, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path


def workspace_figure(report: WorkspaceReport, path: str | Path) -> Path:
    """Reachable insertion region and largest tilts over the insertion plane (DESIGN.md §4)."""
    g = report.grid_mm
    cone = np.degrees(report.cone_half_angle_rad)
    any_tilt = np.degrees(report.max_tilt_any_rad)
    circle = report.requirement("insertion_circle")
    cone_req = report.requirement("insertion_cone")
    t = np.linspace(0, 2 * math.pi, 200)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8), constrained_layout=True)
    for ax, data, title in (
            (axes[0], cone, "cone half-angle reachable in every direction (°)"),
            (axes[1], any_tilt, "largest tilt reachable in some direction (°)")):
        mesh = ax.pcolormesh(g, g, data, shading="auto", cmap="viridis")
        fig.colorbar(mesh, ax=ax, shrink=0.85)
        levels = [0.5 * cone_req["required_apex_deg"]] if ax is axes[0] else [cone_req["max_tilt_deg"]]
        if np.nanmax(data) >= levels[0]:
            cs = ax.contour(g, g, data, levels=levels, colors="w", linewidths=1.2)
            ax.clabel(cs, fmt="%.0f°")
        r_req = 0.5 * circle["required_diameter_mm"]
        ax.plot(r_req * np.cos(t), r_req * np.sin(t), "r--", lw=1.2, label="required 50-mm circle")
        r = report.vertical_reach_radius_mm
        ax.plot(r * np.cos(t), r * np.sin(t), "k-", lw=0.8,
                label=f"vertical-needle reach ({2 * r:.2f} mm)")
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_title(title, fontsize=10)
    legend_outside(fig, axes, ncol=2)
    apex = cone_req["achieved_apex_deg_at_center"]
    shown = ("none (no vertical needle reaches the centre)" if apex is None else f"{apex:.2f}°")
    fig.suptitle(f"Insertion plane z = {circle['insertion_plane_z_mm']:.0f} mm: apex at the centre "
                 f"{shown} (required {cone_req['required_apex_deg']:.0f}°)")
    return save(fig, path)


def informative_figure(iv: InformativeValues, path: str | Path) -> Path:
    """Fig. 12: the x and y components of each informative value over (θ1, Δ).

    Shown along θ1 at the Δ where the parameter's value peaks, one panel per group.
    """
    groups = iv.groups
    fig, axes = plt.subplots(1, len(groups), figsize=(4.2 * len(groups), 3.8), constrained_layout=True)
    theta1 = np.degrees(iv.theta1_rad)
    for ax, group in zip(np.atleast_1d(axes), groups):
        for name in group:
            k = iv.names.index(name)
            comp = iv.components[..., k]           # (n1, n2, 2)
            j = int(np.unravel_index(np.argmax(np.abs(comp)), comp.shape)[1])
            for c, style in ((0, "-"), (1, "--")):  # one colour per parameter across the panels
                ax.plot(theta1, comp[:, j, c], style, lw=1.2, color=f"C{k % 10}",
                        label=f"I({name})_{'xy'[c]}  (Δ = {np.degrees(iv.delta_rad[j]):.1f}°)")
        ax.set_xlabel("θ1 (°)")
        ax.set_ylabel("informative value (mm/rad or mm/mm)")
        ax.set_title("{" + ", ".join(group) + "}", fontsize=10)
        ax.grid(alpha=0.3)
    legend_outside(fig, axes, ncol=4)
    fig.suptitle("Informative values of the error parameters (θ2 = θ1 + Δ, Δ ∈ (30°, 50°))")
    return save(fig, path)


def verification_figure(result, path: str | Path, *, bin_mm: float = 10.0) -> Path:
    """Fig. 19: errors of the original and modified models per group (see ``result.groups``)."""
    n_planes = len(result.z_mm)
    fig, axes = plt.subplots(1, n_planes, figsize=(5.2 * n_planes, 4.0), constrained_layout=True)
    for p, ax in enumerate(np.atleast_1d(axes)):
        groups = result.groups(p, bin_mm=bin_mm)
        labels = [f"{g.label}\n(n={g.original_mm.size})" for g in groups]
        pos = np.arange(len(groups))
        b1 = ax.boxplot([g.original_mm for g in groups], positions=pos - 0.18, widths=0.3, patch_artist=True)
        b2 = ax.boxplot([g.modified_mm for g in groups], positions=pos + 0.18, widths=0.3, patch_artist=True)
        for box in b1["boxes"]:
            box.set_facecolor("0.75")
        for box in b2["boxes"]:
            box.set_facecolor("tab:red")
        ax.set_xticks(pos, labels, fontsize=8)
        ax.set_xlabel("distance of the commanded bottom-stage point from the centre (mm)" if p == 0
                      else "distance of the measured point from the hinge-circle centre (mm)")
        ax.set_ylabel("error (mm)")
        ax.set_title(f"z = {result.z_mm[p]:.0f} mm: original {result.original_error_mm[p]:.3f} mm, "
                     f"modified {result.modified_error_mm[p]:.3f} mm", fontsize=9)
        b1["boxes"][0].set_label("original kinematics")
        b2["boxes"][0].set_label("modified kinematics")
        ax.grid(alpha=0.3, axis="y")
    legend_outside(fig, axes, ncol=2)
    return save(fig, path)


def stage_targeting_figure(stages: dict, path: str | Path) -> Path:
    """Fig. 16: each stage's measured end positions against its commanded targets.

    ``stages`` maps a stage name to ``(commanded_mm (M, 2), measured_mm (M, 2),
    modelled_mm (M, 2))``, the last from the calibrated model at the commanded joints.
    """
    fig, axes = plt.subplots(1, len(stages), figsize=(5.0 * len(stages), 4.8), constrained_layout=True)
    for ax, (name, (commanded, measured, modelled)) in zip(np.atleast_1d(axes), stages.items()):
        err = np.linalg.norm(measured - commanded, axis=-1)
        ax.scatter(commanded[:, 0], commanded[:, 1], s=30, facecolors="none", edgecolors="k",
                   label="commanded (nominal model)")
        ax.scatter(measured[:, 0], measured[:, 1], s=8, c="tab:blue", label="measured")
        ax.scatter(modelled[:, 0], modelled[:, 1], s=4, c="tab:red", label="calibrated model")
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm, stage frame)")
        ax.set_ylabel("y (mm)")
        ax.set_title(f"{name} stage: {len(commanded)} poses, mean |measured − commanded| "
                     f"{err.mean():.3f} mm", fontsize=9)
        ax.grid(alpha=0.3)
    legend_outside(fig, axes, ncol=3)
    return save(fig, path)


def pairs_figure(top_mm: np.ndarray, bottom_mm: np.ndarray, top_of_pair: np.ndarray,
                 bottom_of_pair: np.ndarray, z_top_mm: float, z_bottom_mm: float, path: str | Path) -> Path:
    """Fig. 17: the two stages' grid points and the needle orientations the pairs give.

    ``top_mm``, ``bottom_mm`` are the grid points (stage frames, mm); pair k joins
    ``top_mm[top_of_pair[k]]`` at ``z_top_mm`` and ``bottom_mm[bottom_of_pair[k]]`` at ``z_bottom_mm``.
    """
    fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.6), constrained_layout=True)
    ax = axes[0]
    for i, j in zip(top_of_pair, bottom_of_pair):
        ax.plot([top_mm[i, 0], bottom_mm[j, 0]], [z_top_mm, z_bottom_mm], "-", c="0.55", lw=0.5)
    ax.scatter(top_mm[:, 0], np.full(len(top_mm), z_top_mm), s=30, c="tab:blue", zorder=3, label="top-stage points")
    ax.scatter(bottom_mm[:, 0], np.full(len(bottom_mm), z_bottom_mm), s=30, c="tab:orange", zorder=3,
               label="bottom-stage points")
    tilt = np.degrees(np.arctan(np.linalg.norm(top_mm[top_of_pair] - bottom_mm[bottom_of_pair], axis=-1)
                                / abs(z_top_mm - z_bottom_mm)))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("z (mm, base frame)")
    ax.set_title(f"needle lines seen from the side: tilts 0–{tilt.max():.1f}°", fontsize=9)
    ax.grid(alpha=0.3)
    legend_outside(fig, axes[:1], ncol=2)
    ax = axes[1]
    counts = np.bincount(top_of_pair, minlength=len(top_mm))
    for i, j in zip(top_of_pair, bottom_of_pair):
        ax.plot([top_mm[i, 0], bottom_mm[j, 0]], [top_mm[i, 1], bottom_mm[j, 1]], "-", c="0.6", lw=0.6)
    sc = ax.scatter(top_mm[:, 0], top_mm[:, 1], s=40, c=counts, cmap="viridis", zorder=3)
    fig.colorbar(sc, ax=ax, shrink=0.8, label="pairs from this top point")
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(f"{len(top_of_pair)} pairs of {len(top_mm)} + {len(bottom_mm)} points, seen from above", fontsize=9)
    ax.grid(alpha=0.3)
    return save(fig, path)


def targeting_figure(result, path: str | Path) -> Path:
    """Fig. 18: measured (blue), original (black) and modified (red) needle-line intersections."""
    n_planes = len(result.z_mm)
    fig, axes = plt.subplots(1, n_planes, figsize=(5.0 * n_planes, 4.8), constrained_layout=True)
    for p, ax in enumerate(np.atleast_1d(axes)):
        for pts, colour, label in ((result.original_mm[p], "k", "original kinematics"),
                                   (result.modified_mm[p], "tab:red", "modified kinematics"),
                                   (result.measured_mm[p], "tab:blue", "measured")):
            ax.scatter(pts[:, 0], pts[:, 1], s=9, c=colour, label=label, alpha=0.8)
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_title(f"z = {result.z_mm[p]:.0f} mm", fontsize=10)
        ax.grid(alpha=0.3)
    legend_outside(fig, axes, ncol=3)
    return save(fig, path)


def methods_figure(stage_results: dict, paper_tables: dict, path: str | Path) -> Path:
    """Length errors (δr, δd1, δd2) found by each method, per stage, against the ±5 mm band."""
    names = ("dr", "dd1", "dd2")
    stages = list(stage_results)
    fig, axes = plt.subplots(1, len(stages), figsize=(5.4 * len(stages), 4.0), constrained_layout=True)
    for ax, stage in zip(np.atleast_1d(axes), stages):
        methods = list(stage_results[stage])
        rows = [(m, [stage_results[stage][m]["parameters"][n] for n in names]) for m in methods]
        rows += [(f"paper {k}", [paper_tables[stage][k]["parameters"][n] for n in names])
                 for k in ("infopso", "pso")]
        width = 0.8 / len(rows)
        x = np.arange(len(names))
        for i, (label, vals) in enumerate(rows):
            hatch = "//" if label.startswith("paper") else None
            ax.bar(x + (i - 0.5 * (len(rows) - 1)) * width, vals, width, label=label, hatch=hatch,
                   edgecolor="k", linewidth=0.4)
        ax.axhspan(-5, 5, color="tab:green", alpha=0.12, label="physical (|error| ≤ 5 mm)")
        ax.set_yscale("symlog", linthresh=5.0)
        ax.set_ylim(bottom=-8.0)
        ax.set_xticks(x, ["δr", "δd1", "δd2"])
        ax.set_ylabel("identified length error (mm, symlog)")
        ax.set_title(f"{stage} stage", fontsize=10)
        ax.grid(alpha=0.3, axis="y")
    legend_outside(fig, axes, ncol=4)
    return save(fig, path)
