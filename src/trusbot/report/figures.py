"""The figures of the report (matplotlib, Agg backend, PNG files)."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..workspace import WorkspaceReport  # noqa: E402

__all__ = ["workspace_figure", "save"]


def save(fig, path: str | Path) -> Path:
    """Save and close a figure; returns the path."""
    path = Path(path)
    fig.savefig(path, dpi=110, bbox_inches="tight")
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
        ax.legend(loc="lower right", fontsize=7)
    fig.suptitle(f"Insertion plane z = {circle['insertion_plane_z_mm']:.0f} mm: apex at the centre "
                 f"{cone_req['achieved_apex_deg_at_center']:.2f}° (required {cone_req['required_apex_deg']:.0f}°)")
    return save(fig, path)
