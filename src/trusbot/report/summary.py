"""The demo's summary on the terminal: our numbers beside the paper's (from :mod:`trusbot.paper`)."""

from __future__ import annotations

from typing import Any, Mapping

from .. import paper

__all__ = ["demo_summary"]


def _arrow(before: float, after: float) -> str:
    return f"{before:.3f} -> {after:.3f}"


def demo_summary(results: Mapping[str, Any]) -> str:
    """A few lines comparing a demo's ``results`` (results.json) with the paper.

    Stage errors before and after InfoPSO (Tables 2–3), whether each method's lengths are
    physical, the verification errors at both planes (Fig. 18), and the planned insertion's
    tip error.
    """
    t2 = results["tables_2_3"]
    v = results["verification"]["ours"]["infopso"]
    lines = [f"{'':34s}{'ours (mm)':>18s}{'paper (mm)':>18s}"]  # errors in mm
    for stage, table in paper.STAGE_TABLES.items():
        o = t2[stage]["ours"]["infopso"]
        ours = f"{o['initial_error_mm']:.3f} -> {o['average_error_mm']:5.3f}"
        theirs = _arrow(table["initial"]["average_error_mm"], table["infopso"]["average_error_mm"])
        lines.append(f"{stage + ' stage error (InfoPSO)':34s}{ours:>18s}{theirs:>18s}")
    for stage in paper.STAGE_TABLES:
        flags = " ".join(f"{m}:{'ok' if row['physical'] else 'UNPHYSICAL'}"
                         for m, row in t2[stage]["ours"].items())
        lines.append(f"{stage + ' stage lengths':34s}{flags}")
    fig18 = paper.FIG18
    for i, z in enumerate(v["z_mm"]):
        ours = f"{v['original_error_mm'][i]:.3f} -> {v['modified_error_mm'][i]:5.3f}"
        theirs = _arrow(fig18["original_error_mm"][i], fig18["modified_error_mm"][i])
        lines.append(f"{f'verification z = {z:.0f} mm':34s}{ours:>18s}{theirs:>18s}")
    ins = results["insertion"]["runs"]["calibrated"]
    lines.append(f"{'planned insertion tip error':34s}{ins['tip_error_mm']:14.3f} mm")
    chain = results.get("chain")
    if chain:
        reg = chain["registration"]
        lines.append(f"{'registration FRE / TRE at centroid':34s}{reg['fre_mm']:8.3f} / "
                     f"{reg['predicted_tre_at_centroid_mm']:.3f} mm")
        inside = sum(t["inside_95"] for t in chain["targets"])
        lines.append(f"{'tip error (95 %), insertion plane':34s}"
                     f"{chain['radius_map']['median_radius_95_mm']:8.3f} mm median; true tip inside "
                     f"for {inside} of {len(chain['targets'])} image targets")
        plane = chain.get("plane_targets") or []
        if plane:
            inside = sum(t["inside_95"] for t in plane)
            lines.append(f"{'sagittal-image targets':34s}true tip inside the 95 % ellipsoid for {inside} "
                         f"of {len(plane)}")
    return "\n".join(lines)
