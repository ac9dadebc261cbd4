"""The demo's report: one self-contained HTML page (figures embedded) that links its data."""

from __future__ import annotations

import base64
import html
import math
import re
from pathlib import Path
from statistics import median

from ..tolerances import PHYSICAL_LENGTH_LIMIT_MM
from ..params import NeedleDriverGeometry

from .chain_html import chain_section
from .compliance_html import compliance_section
from .numbers import fixed, significant
from .serial_html import serial_section
from .tissue_html import tissue_section

__all__ = ["render_report"]

# Responsive: the page fits any width from a phone's 320 px up (tables scroll inside their own
# box, figures take the full width, long words and code break), as tests/report checks in Chromium.
_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;max-width:1100px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.45;overflow-wrap:break-word}
.scroll{overflow-x:auto;max-width:100%;-webkit-overflow-scrolling:touch}
.scroll table{margin:.4em 0}
code{overflow-wrap:anywhere}
h1{font-size:1.7em;margin-bottom:.2em}h2{margin-top:2em;border-bottom:1px solid #ccc;padding-bottom:.2em}
table{border-collapse:collapse;margin:.8em 0;font-size:.88em}
th,td{border:1px solid #ccc;padding:.25em .55em;text-align:right}
th{background:#f3f3f3}td.l,th.l{text-align:left}td:not(.l){white-space:nowrap}
tr.paper td{background:#fbf7e9}tr.truth td{background:#eef6ee}
.bad{color:#b00020;font-weight:600}.good{color:#176b2c;font-weight:600}
.note{background:#f5f8fc;border-left:4px solid #4a7ab5;padding:.5em .9em;margin:1em 0}
.warn{background:#fff6f0;border-left:4px solid #d26a1e;padding:.5em .9em;margin:1em 0}
figure{margin:1em 0}figcaption{font-size:.9em;color:#444}img{display:block;width:100%;height:auto}
code{background:#f3f3f3;padding:0 .2em}
"""

_NAMES = ("dtheta1", "dtheta2", "dr", "dd1", "dd2", "dx", "dy")
_LABEL = {"dtheta1": "δθ1 (rad)", "dtheta2": "δθ2 (rad)", "dr": "δr (mm)", "dd1": "δd1 (mm)",
          "dd2": "δd2 (mm)", "dx": "δx (mm)", "dy": "δy (mm)"}
_METHOD = {"infopso": "InfoPSO", "pso": "traditional PSO", "lm": "LM (least squares)",
           "map": "MAP (tolerance priors)"}


def _f(v, digits=3) -> str:
    """A number in fixed point (:func:`.numbers.fixed`); beyond 1e5 or below the last decimal,
    in significant digits (:func:`.numbers.significant`)."""
    if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v != 0 \
            and (abs(v) >= 1e5 or abs(v) < 10 ** -(digits + 1)):
        return significant(v)
    return fixed(v, digits)


def _scrolling_tables(text: str) -> str:
    """Every table of the page in its own horizontally scrolling box (the page never does)."""
    return re.sub(r"</table>", "</table></div>", re.sub(r"<table\b", "<div class='scroll'><table", text))


def _gif_frames(path: Path) -> tuple[int, float]:
    """Frames and playing time (s) of a GIF, read from the file (Pillow merges repeated frames)."""
    from PIL import Image
    with Image.open(path) as im:
        n = getattr(im, "n_frames", 1)
        total_ms = 0
        for k in range(n):
            im.seek(k)
            total_ms += im.info.get("duration", 0)
    return n, total_ms / 1000.0


def _table(header, rows, classes=None) -> str:
    out = ["<table><tr>" + "".join(f"<th class='l'>{h}</th>" if i == 0 else f"<th>{h}</th>"
                                   for i, h in enumerate(header)) + "</tr>"]
    for k, row in enumerate(rows):
        cls = f" class='{classes[k]}'" if classes and classes[k] else ""
        out.append(f"<tr{cls}>" + "".join(f"<td class='l'>{c}</td>" if i == 0 else f"<td>{c}</td>"
                                          for i, c in enumerate(row)) + "</tr>")
    return "".join(out) + "</table>"


def _figure(out_dir: Path, name: str, caption: str) -> str:
    data = base64.b64encode((out_dir / name).read_bytes()).decode("ascii")
    mime = "image/gif" if name.endswith(".gif") else "image/png"
    return (f"<figure><img alt='{html.escape(name)}' src='data:{mime};base64,{data}'>"
            f"<figcaption><b>{html.escape(name)}</b> — {caption}</figcaption></figure>")


def _met(flag: bool) -> str:
    return "<span class='good'>met</span>" if flag else "<span class='bad'>not met</span>"


def render_report(r: dict, out_dir: Path) -> str:
    """HTML text of the report for the results dict of :func:`trusbot.report.demo.run_demo`."""
    out_dir = Path(out_dir)
    m = r["meta"]
    parts = [f"<!doctype html><html lang='en'><head><meta charset='utf-8'>"
             "<meta name='viewport' content='width=device-width, initial-scale=1'>"
             f"<title>trusbot demo report</title><style>{_CSS}</style></head><body>",
             "<h1>trusbot: the paper's experiment on the digital twin</h1>",
             f"<p>Scenario <b>{html.escape(m['scenario'])}</b>, seed {m['seed']}, trusbot {m['trusbot_version']}"
             + (" (quick setting)" if m.get("quick") else "") + ". "
             "A virtual robot with known true errors (the paper's Table 5) and an optical tracker "
             f"(σ = {_f(m['tracker_sigma_mm'], 3)} mm per axis) replaces the hardware. "
             "Every number below was computed by this "
             "run; the paper's published values stand beside ours in shaded rows. "
             "Units: mm and rad.</p>"]
    parts.append(_summary(r))
    parts.append(_homing(r))
    parts.append(_workspace(r, out_dir))
    parts.append(_table1(r, out_dir))
    parts.append(_stages(r, out_dir))
    parts.append(_assembly(r, out_dir))
    parts.append(_table5(r))
    parts.append(_verification(r, out_dir))
    parts.append(serial_section(r))
    parts.append(_insertion(r, out_dir))
    parts.append(chain_section(r, _figure(out_dir, "tip_error.png", "left: the predicted 95 % tip error over "
                                          "the insertion plane; right: predicted radius against the actual "
                                          "error on the twin, per target picked in the image")
                               if r.get("chain") else None))
    parts.append(compliance_section(r, _figure(out_dir, "deflection.png", "the load's deflection over each "
                                               "stage's workspace on the paper-load twin: measured (what "
                                               "the compliance fit's rigid part leaves) and modelled")
                                    if r.get("compliance") else None))
    parts.append(tissue_section(r, out_dir))
    parts.append(_files(r))
    parts.append("</body></html>")
    return _scrolling_tables("\n".join(parts))


def _summary(r) -> str:
    t2 = r["tables_2_3"]
    v = r["verification"]["ours"]["infopso"]
    ins = r["insertion"]["runs"]
    rows = [
        ["top stage average error (InfoPSO)", f"{_f(t2['top']['ours']['infopso']['initial_error_mm'])} → "
         f"{_f(t2['top']['ours']['infopso']['average_error_mm'])}", "2.778 → 1.499"],
        ["bottom stage average error (InfoPSO)", f"{_f(t2['bottom']['ours']['infopso']['initial_error_mm'])} → "
         f"{_f(t2['bottom']['ours']['infopso']['average_error_mm'])}", "1.543 → 0.975"],
        ["two-stage (assembly) average error, eq. (8) (InfoPSO)",
         f"{_f(r['table4']['ours']['infopso']['initial_error_mm'])} → "
         f"{_f(r['table4']['ours']['infopso']['average_error_mm'])}",
         f"{_f(r['table4']['paper']['designed']['average_error_mm'])} → "
         f"{_f(r['table4']['paper']['identified']['average_error_mm'])}"],
        [f"verification at z = {v['z_mm'][0]:.0f} mm (original → modified)",
         f"{_f(v['original_error_mm'][0])} → {_f(v['modified_error_mm'][0])}", "1.497 → 0.963"],
        [f"verification at z = {v['z_mm'][1]:.0f} mm (original → modified)",
         f"{_f(v['original_error_mm'][1])} → {_f(v['modified_error_mm'][1])}", "2.654 → 1.846"],
        ["planned insertion: tip error, calibrated / nominal model",
         f"{_f(ins['calibrated']['tip_error_mm'])} / {_f(ins['nominal']['tip_error_mm'])}", "—"],
    ]
    serial = r.get("serial", {})
    for part, label in (("probe", "probe manipulator (marker)"), ("needle", "needle driver (tip)")):
        if part in serial:
            rows.append([f"{label} average error, nominal → MAP",
                         f"{_f(serial[part]['initial_error_mm'])} → {_f(serial[part]['average_error_mm'])}",
                         "— (not in the paper)"])
    chain = r.get("chain")
    if chain:  # the whole chain (section 10): registration, then targets driven on the twin
        reg = chain["registration"]
        rows.append([f"registration from {reg['n_fiducials']} needle-tip fiducials: FRE / predicted TRE "
                     "at their centroid", f"{_f(reg['fre_mm'])} / {_f(reg['predicted_tre_at_centroid_mm'])}",
                     "— (not in the paper)"])
        for key, label in (("targets", "targets picked in the registered image"),
                           ("plane_targets", "targets picked in the sagittal image")):
            targets = chain.get(key) or []
            if targets:
                inside = sum(t["inside_95"] for t in targets)
                pred = median([t["predicted_95_mm"] for t in targets])
                actual = median([t["actual_error_mm"] for t in targets])
                rows.append([f"whole chain, {len(targets)} {label}: median predicted 95 % tip error / median "
                             f"true tip error (true tip inside the 95 % ellipsoid for {inside} of {len(targets)})",
                             f"{_f(pred)} / {_f(actual)}", "— (not in the paper)"])
    return "<h2>Summary</h2>" + _table(["", "ours (mm)", "paper (mm)"], rows)



def _homing(r) -> str:
    h = r["homing"]
    counts = ", ".join(f"{k} {v:.2f}" for k, v in h["home_error_counts"].items())
    return ("<h2>1. Homing</h2><p>Each disc turned until its optical switch tripped; home = switch "
            "+ configured offset. The true switches sit δθ from their CAD angles (the home-offset "
            "errors the calibration must find); the trip is seen at the next encoder count "
            f"({_f(h['encoder_rad_per_count'] * 1e6, 1)} µrad per count), so the home was found within one "
            f"count of the truth (in counts: {counts}).</p>")


def _workspace(r, out_dir) -> str:
    rows = []
    req = {q["name"]: q for q in r["workspace"]["requirements"]}
    c, d, k = req["insertion_circle"], req["insertion_depth"], req["insertion_cone"]
    rows.append(["insertion points cover a circle (diameter)", f"{_f(c['required_diameter_mm'], 1)} mm",
                 f"{_f(c['achieved_diameter_mm'], 2)} mm (vertical needle)", _met(c["met"])])
    rows.append(["depth beyond the insertion point", f"> {_f(d['required_depth_mm'], 0)} mm",
                 f"{_f(d['achieved_depth_mm'], 1)} mm", _met(d["met"])])
    rows.append(["insertion cone (apex angle) at the centre", f"{_f(k['required_apex_deg'], 0)}°",
                 f"{_f(k['achieved_apex_deg_at_center'], 2)}°", _met(k["met"])])
    z = c["insertion_plane_z_mm"]
    half = 0.5 * k["achieved_apex_deg_at_center"]
    frac_cone = k["fraction_of_circle_meeting_cone"]
    where_cone = ("nowhere on the required circle" if frac_cone == 0 else
                  "on the whole required circle" if frac_cone == 1 else
                  f"on {100 * frac_cone:.0f} % of the required circle only")
    cone_text = (f"The designed geometry {'meets' if k['met'] else '<b>does not</b> meet'} the "
                 f"{_f(k['required_apex_deg'], 0)}° cone: the full cone is reachable {where_cone} "
                 f"(the share of the {_f(c['required_diameter_mm'], 0)}-mm circle where every direction within "
                 f"{_f(0.5 * k['required_apex_deg'], 1)}° of the axis is reachable, on the grid of the figure). "
                 f"At the centre, a needle through (0, 0, {_f(z, 0)}) can tilt only "
                 f"atan({_f(k['center_stage_reach_mm'], 3)}/{_f(k['center_stage_height_mm'], 0)}) = {_f(half, 2)}° "
                 f"before the {html.escape(k['center_limited_by_stage'])} stage "
                 f"(reach {_f(k['center_stage_reach_mm'], 3)} mm "
                 f"at {_f(k['center_stage_height_mm'], 0)} mm from the insertion plane) runs out of reach: apex "
                 f"{_f(k['achieved_apex_deg_at_center'], 2)}°. The paper states the requirement but reports no tilt; "
                 f"we compute it. A {_f(k['max_tilt_deg'], 0)}° tilt (the planner's limit) is reachable in some "
                 f"direction on {100 * k['fraction_of_circle_reaching_max_tilt_some_direction']:.0f} % of the circle.")
    default_stroke = NeedleDriverGeometry().insertion_limits_mm[1]
    stroke_source = ("trusbot's default (DESIGN.md §3): the paper gives no stroke, so this verdict rests on "
                     "an assumption" if d["needle_stroke_mm"] == default_stroke else "from the geometry file")
    depth_text = (f"The depth verdict rests on a needle stroke of {_f(d['needle_stroke_mm'], 0)} mm, "
                  f"{stroke_source}; the stroke less the {_f(d['bottom_stage_to_plane_mm'], 0)} mm from the "
                  f"bottom stage to the insertion plane is the depth.")
    return ("<h2>2. Workspace requirements (paper §2)</h2>" + _table(["requirement", "required", "achieved", ""], rows)
            + f"<div class='{'note' if k['met'] else 'warn'}'>{cone_text}</div>"
            + f"<div class='note'>{depth_text}</div>"
            + _figure(out_dir, "workspace.png", "left: the cone half-angle reachable in every direction; right: the "
                      f"largest tilt reachable in some direction, over the insertion plane z = {_f(z, 0)} mm. The "
                      "dashed red circle is the required region, the black one the vertical-needle reach."))


def _table1(r, out_dir) -> str:
    t = r["table1"]
    rows = [[n, _f(t["ours"][n], 3), _f(t["paper"][n], 1), _f(t["tolerance_scaled_mm"][n], 2),
             _f(t["collinearity_index"][n], 1)] for n in _NAMES]
    groups = " → ".join("{" + ", ".join(g) + "}" for g in t["groups"])
    lo, hi = t["delta_range_deg"]
    # the paper prints one decimal: agreement is to within half of it
    others = [n for n in _NAMES if n not in ("dtheta1", "dtheta2")]
    differ = [n for n in others if abs(t["ours"][n] - t["paper"][n]) > 0.05 + 1e-9]
    agreement = ("The other values agree to the paper's printed digit." if not differ else
                 "The other values agree to the paper's printed digit except "
                 + ", ".join(f"{n} ({_f(t['ours'][n], 2)} vs {_f(t['paper'][n], 1)})" for n in differ) + ".")
    return ("<h2>3. Informative values (Table 1, Fig. 12)</h2>"
            + _table(["parameter", "max informative value (ours)", "paper Table 1",
                      "× tolerance (mm)", "collinearity index γ"], rows)
            + f"<p>Groups by order of magnitude, derived from our values (not typed in): <b>{groups}</b> — "
            "the paper's three InfoPSO steps.</p>"
            f"<div class='note'>Ours {_f(t['ours']['dtheta1'], 1)} vs the paper's {_f(t['paper']['dtheta1'], 1)} "
            f"for δθ: both maxima are taken on a grid; on the open interval Δ ∈ ({_f(lo, 0)}°, {_f(hi, 0)}°) "
            f"sampled every 0.5° the maximum sits at Δ = {_f(t['dtheta_peak_delta_deg'], 1)}°, where ∂ρ/∂Δ grows "
            f"steeply towards the singular Δ = {_f(t['delta_singular_deg'], 2)}°, so the value depends on the "
            f"sampling; the paper's sampling is not given. {agreement} "
            "<b>Informative value is not identifiability</b>: scaled by a typical manufacturing error the "
            "ranking changes (δd1 moves the end more than δθ), and the collinearity index shows that δr, "
            "δθ and δd1 are nearly combinations of each other (γ ≫ 10) while δx, δy are independent (γ = 1).</div>"
            + _figure(out_dir, "informative.png", "x (solid) and y (dashed) components of each parameter's informative "
                      "value along θ1, at the Δ where it peaks; one panel per InfoPSO group (Fig. 12)."))


def _stages(r, out_dir) -> str:
    n_poses = r["tables_2_3"]["top"]["n_poses"]
    parts = ["<h2>4. Single-stage calibration (Tables 2 and 3, Fig. 16)</h2>",
             f"<p>Each stage ran the {n_poses}-pose protocol (radial traces, repeated, approached alternately "
             "outwards and inwards) and was calibrated by four methods from the same data. "
             "Average error = sqrt of eq. (7).</p>",
             _figure(out_dir, "stage_targeting.png", "Fig. 16 counterpart: each stage's commanded targets "
                     "(nominal model), the tracked end positions and the calibrated (InfoPSO) model at the "
                     "commanded joints, in the stage frame.")]
    for stage, num in (("top", 2), ("bottom", 3)):
        t = r["tables_2_3"][stage]
        header = ["source"] + [_LABEL[n] for n in _NAMES] + ["average error (mm)", "physical"]
        rows, classes = [], []
        p = t["paper"]
        rows.append(["paper: initial value"] + ["0"] * 7 + [_f(p["initial"]["average_error_mm"]), ""])
        classes.append("paper")
        ours0 = t["ours"]["infopso"]["initial_error_mm"]
        rows.append(["ours: initial value"] + ["0"] * 7 + [_f(ours0), ""])
        classes.append("")
        for method in ("infopso", "pso"):
            rows.append([f"paper: {_METHOD[method]}"] + [_f(p[method]["parameters"][n]) for n in _NAMES]
                        + [_f(p[method]["average_error_mm"]),
                           _f(max(abs(p[method]["parameters"][n]) for n in ("dr", "dd1", "dd2"))
                              <= PHYSICAL_LENGTH_LIMIT_MM)])
            classes.append("paper")
        for method, row in t["ours"].items():
            cells = [_f(row["parameters"][n]) + (f" ± {_f(row['std'][n], 3)}" if "std" in row else "")
                     for n in _NAMES]
            flag = "<span class='good'>yes</span>" if row["physical"] else "<span class='bad'>no</span>"
            rows.append([f"ours: {_METHOD[method]}"] + cells + [_f(row["average_error_mm"]), flag])
            classes.append("")
        rows.append(["twin's truth"] + [_f(t["truth"][n]) for n in _NAMES] + ["", ""])
        classes.append("truth")
        mp = t["ours"]["map"]
        parts.append(f"<h3>Table {num}: {stage} stage</h3>" + _table(header, rows, classes))
        parts.append(
            f"<p>Identifiability of this protocol: condition number of the Jacobian "
            f"{significant(mp['condition_number_unscaled'])} (unscaled), {significant(mp['condition_number_scaled'])} "
            f"with columns scaled by the tolerances; observability index O1 = {_f(mp['o1'], 3)}. "
            f"MAP's residual scale σ̂ = {_f(mp['residual_sigma_mm'], 3)} mm per axis.</p>")
        for method, row in t["ours"].items():
            for w in row["warnings"]:
                # the observability warning is the same for every method: show it once, with MAP's
                if method == "map" or w.startswith("unphysical"):
                    parts.append(f"<div class='warn'><b>{_METHOD[method]}</b>: {html.escape(w)}</div>")
    parts.append(_stages_note(r))
    parts.append(_figure(out_dir, "calibration_methods.png",
                         "identified length errors per method and stage (symlog scale; hatched: the paper's). "
                         f"The green band is |error| ≤ {_f(PHYSICAL_LENGTH_LIMIT_MM, 0)} mm."))
    return "".join(parts)


def _stages_note(r) -> str:
    """What the stage tables show, judged from this run's numbers (it differs per scenario)."""
    t = r["tables_2_3"]
    out = []
    for stage in ("top", "bottom"):
        ours, var = t[stage]["ours"], t[stage]["variants"]
        lo, hi = t[stage]["protocol_delta_deg"]
        physical = [_METHOD[m] for m, row in ours.items() if row["physical"]]
        unphysical = [_METHOD[m] for m, row in ours.items() if not row["physical"]]
        lm, pso, info = ours["lm"], ours["pso"], ours["infopso"]
        text = [f"<b>{stage} stage.</b> Over this protocol's Δ ∈ [{_f(lo, 1)}°, {_f(hi, 1)}°] the data see only "
                "ρ(Δ), so δθ2 − δθ1, δr, δd1 and δd2 trade against each other along a valley (condition number "
                f"{significant(ours['map']['condition_number_unscaled'])}). Physical lengths (|error| ≤ "
                f"{_f(PHYSICAL_LENGTH_LIMIT_MM, 0)} mm): "
                + (", ".join(physical) or "none") + "; unphysical: " + (", ".join(unphysical) or "none") + ". "
                "(The paper's traditional PSO returned "
                f"δr = {_f(t[stage]['paper']['pso']['parameters']['dr'], 1)} mm.)"]
        if lm["success"] and not lm["physical"]:
            text.append(f"The least-squares optimum of these data (LM, converged) lies "
                        f"{_f(lm['max_length_error_mm'], 1)} mm along the valley: the unmodeled effects of the "
                        "scenario push an unconstrained fit that finishes into unphysical lengths.")
        elif lm["success"]:
            text.append(f"The least-squares optimum of these data (LM, converged) is physical "
                        f"(largest length error {_f(lm['max_length_error_mm'], 2)} mm, average error "
                        f"{_f(lm['average_error_mm'], 4)} mm).")
        pso_state = ("converged" if pso["success"] else
                     f"did <b>not</b> converge: it stopped at its cap of {var['pso_max_iter']} iterations × "
                     f"{var['pso_particles']} particles")
        text.append(f"Our traditional PSO {pso_state}, at a largest length error of "
                    f"{_f(pso['max_length_error_mm'], 1)} mm and average error {_f(pso['average_error_mm'], 4)} mm"
                    + ("; where it differs from LM it had not finished, so 'it slides along the valley' is "
                       "partly 'it did not finish'." if not pso["success"] else "."))
        eq = var["pso_equal_budget"]
        text.append(f"At InfoPSO's budget of {var['infopso_nfev']} fitness evaluations, PSO reaches "
                    f"{_f(eq['average_error_mm'], 4)} mm with a largest length error of "
                    f"{_f(eq['max_length_error_mm'], 1)} mm ({'physical' if eq['physical'] else 'unphysical'}); "
                    f"InfoPSO {_f(info['average_error_mm'], 4)} mm and {_f(info['max_length_error_mm'], 2)} mm.")
        pr = var["infopso_paper_rule"]
        text.append(f"InfoPSO under the paper's own stopping rule (sweep until no parameter changes; no seeding): "
                    f"{html.escape(pr['message'])}, {pr['nfev']} evaluations, {_f(pr['average_error_mm'], 4)} mm, "
                    f"largest length error {_f(pr['max_length_error_mm'], 2)} mm "
                    f"({'physical' if pr['physical'] else 'unphysical'}).")
        if pr["physical"] and info["physical"]:
            text.append("Both rules stay physical, so our additions (the no-gain stop and seeding each step "
                        f"with the present values) are not what keeps InfoPSO physical; they save "
                        f"{100 * (1 - info['nfev'] / pr['nfev']):.0f} % of the evaluations.")
        elif info["physical"]:
            text.append("Only our rule stays physical here: the paper's rule lets the sweeps creep along "
                        "the valley.")
        if ours["map"]["physical"]:
            text.append("MAP stays physical because its priors hold the lengths within their tolerances, and "
                        "it says how sure it is (± one standard deviation).")
        out.append("<p>" + " ".join(text) + "</p>")
    return "<div class='note'>" + "".join(out) + "</div>"


def _assembly(r, out_dir) -> str:
    t = r["table4"]
    header = ["source", "z_t (mm)", "z_b (mm)", "δx_t", "δy_t", "δx_b", "δy_b", "average error (mm)"]
    p = t["paper"]
    keys = ("z_t_mm", "z_b_mm", "dx_t", "dy_t", "dx_b", "dy_b", "average_error_mm")
    rows = [["paper: designed"] + [_f(p["designed"][k]) for k in keys],
            ["paper: identified"] + [_f(p["identified"][k]) for k in keys]]
    classes = ["paper", "paper"]
    for method, row in t["ours"].items():
        pr = row["parameters"]
        rows.append([f"ours: {_METHOD[method]}", _f(row["z_t_mm"]), _f(row["z_b_mm"]), _f(pr["dx_t"]),
                     _f(pr["dy_t"]), _f(pr["dx_b"]), _f(pr["dy_b"]),
                     f"{_f(row['initial_error_mm'])} → {_f(row['average_error_mm'])}"])
        classes.append("")
    tr, z0 = t["truth"], t["designed_z_mm"]
    rows.append(["twin's truth", _f(z0["z_t_mm"] + tr["dz_t"]), _f(z0["z_b_mm"] + tr["dz_b"]), _f(tr["dx_t"]),
                 _f(tr["dy_t"]), _f(tr["dx_b"]), _f(tr["dy_b"]), ""])
    classes.append("truth")
    alpha2 = 1.0 - t["alpha1"]
    ours0 = t["ours"]["infopso"]["initial_error_mm"]
    paper0 = p["designed"]["average_error_mm"]
    bound = t["paper_initial_lower_bound_mm"]
    compare = "larger" if ours0 > paper0 else "smaller"
    note = (f"Our initial error ({_f(ours0)} mm) is {compare} than the paper's {_f(paper0)} mm. With α2 = "
            f"{_f(alpha2, 2)}, an insertion-point error of at least |δz_b| = {_f(abs(t['paper_dz_b_mm']), 2)} mm "
            f"(the paper's own Table 4) alone gives sqrt({_f(alpha2, 2)})·{_f(abs(t['paper_dz_b_mm']), 2)} = "
            f"{_f(bound)} mm"
            + (f", so the paper's Table 4 implies an initial error above its {_f(paper0)} mm; we cannot reproduce "
               "that figure and report ours." if bound > paper0 else
               f", below the paper's {_f(paper0)} mm, so its figure is consistent with this bound."))
    weak = t["ours"]["map"].get("weakly_identified", [])
    weak_text = "".join(
        f"<div class='warn'><b>{html.escape(w['name'])} is weakly identified</b> by these pairs: MAP finds "
        f"{_f(w['found'], 2)} ± {_f(w['std'], 2)} mm (truth {_f(w['truth'], 2)} mm; "
        f"prior ± {_f(w['prior_sd'], 1)} mm). "
        f"Its posterior sd exceeds {_f(w['limit_sd_mm'], 1)} mm, so its 95 % interval is wider than "
        f"±{_f(1.96 * w['limit_sd_mm'], 1)} mm: treat this offset as uncertain.</div>" for w in weak)
    return ("<h2>5. Two-stage calibration (Table 4, Fig. 17)</h2>"
            f"<p>{t['n_pairs']} neighbour pairs of the two stages' grids; six offsets in one step, the stage errors "
            f"fixed; fitness eq. (8) with α1 = {_f(t['alpha1'], 2)}, α2 = {_f(alpha2, 2)}.</p>"
            + _figure(out_dir, "pairs.png", "Fig. 17 counterpart: the grid points of both stages (stage frames) "
                      "and the pairs that orient the needle driver.")
            + _table(header, rows, classes) + weak_text
            + f"<div class='note'>{note}</div>")


def _table5(r) -> str:
    t = r["table5"]
    keys = ("dtheta1", "dtheta2", "r_mm", "d1_mm", "d2_mm", "dx", "dy", "z_mm")
    header = ["source", "δθ1 (rad)", "δθ2 (rad)", "r* (mm)", "d1* (mm)", "d2* (mm)", "δx (mm)", "δy (mm)", "z* (mm)"]
    rows, classes = [], []
    for stage in ("top", "bottom"):
        rows.append([f"paper: {stage}"] + [_f(t["paper"][stage][k]) for k in keys])
        classes.append("paper")
        for method, vals in t["ours"].items():
            rows.append([f"ours ({_METHOD[method]}): {stage}"] + [_f(vals[stage][k]) for k in keys])
            classes.append("")
        rows.append([f"twin's truth: {stage}"] + [_f(t["truth"][stage][k]) for k in keys])
        classes.append("truth")
    return ("<h2>6. Final parameters (Table 5)</h2><p>δx, δy include the assembly offsets, as in the paper; "
            "<code>calibration.json</code> holds the InfoPSO result (usable with <code>--params</code>), "
            "<code>calibration_map.json</code> the MAP one.</p>" + _table(header, rows, classes))


def _verification(r, out_dir) -> str:
    v = r["verification"]
    p = v["paper"]
    rows, classes = [], []
    for i, z in enumerate(p["z_mm"]):
        rows.append([f"paper, z = {z:.0f}", _f(p["original_error_mm"][i]), _f(p["modified_error_mm"][i]),
                     f"{100 * p['reduction_computed'][i]:.1f} %"])
        classes.append("paper")
        for method, res in v["ours"].items():
            rows.append([f"ours ({_METHOD[method]}), z = {z:.0f}", _f(res["original_error_mm"][i]),
                         _f(res["modified_error_mm"][i]), f"{100 * res['reduction'][i]:.1f} %"])
            classes.append("")
    return ("<h2>7. Verification (Figs. 18 and 19)</h2>"
            f"<p>{v['n_poses']} needle poses at positions not used for calibration (a grid shifted by half a "
            "pitch); measured and model needle lines intersected with "
            + " and ".join(f"z = {z:.0f} mm" for z in v["ours"]["infopso"]["z_mm"]) + ".</p>"
            + _table(["", "original model (mm)", "modified model (mm)", "reduction (before − after)/before"],
                     rows, classes)
            + "<div class='note'>The paper states a 43.8 % reduction at the needle tip. That is "
            f"(2.654 − 1.846)/1.846 = {100 * p['stated_reduction_as_computed_by_paper']:.1f} %, the change divided "
            f"by the <i>after</i> value; as (before − after)/before it is {100 * p['reduction_computed'][1]:.1f} %, "
            "which is what we compute for our numbers too.</div>"
            + _figure(out_dir, "targeting.png", "intersections of the measured (blue), original (black) and "
                      "modified (red) needle lines with the two planes (Fig. 18). Red lies on blue where the "
                      "calibration works.")
            + _figure(out_dir, "verification_boxplots.png", _boxplot_caption(v)))


def _boxplot_caption(v) -> str:
    """Fig. 19's caption, from the groups' statistics."""
    z_mm = v["ours"]["infopso"]["z_mm"]
    parts = [f"Fig. 19: at z = {z_mm[0]:.0f} mm the poses are grouped by the commanded bottom-stage point's distance "
             "from the centre (as the paper does), elsewhere by 10-mm bins of the measured point's distance."]
    for z, groups in zip(z_mm, v["groups"]):
        lower = [g["label"] for g in groups if g["lower"]]
        tighter = [g["label"] for g in groups if g["tighter"]]
        exceptions = [f"{g['label']} mm ({'higher median' if not g['lower'] else ''}"
                      f"{', ' if not g['lower'] and not g['tighter'] else ''}"
                      f"{'wider IQR' if not g['tighter'] else ''})"
                      for g in groups if not (g["lower"] and g["tighter"])]
        parts.append(f"At z = {z:.0f} mm the modified model's median is lower in {len(lower)} of {len(groups)} "
                     f"groups and its interquartile range tighter in {len(tighter)} of {len(groups)}"
                     + (f"; not in {', '.join(exceptions)}." if exceptions else "."))
    return " ".join(parts)


def _insertion(r, out_dir) -> str:
    ins = r["insertion"]
    rows = []
    parts = "positioner, probe and needle driver" if r.get("serial") else "positioner only"
    for label, run in ins["runs"].items():
        rows.append([f"{label} model" + (f" ({parts})" if label == "calibrated" else ""),
                     _f(run["tilt_deg"], 2) + "°", _f(run["depth_mm"], 2),
                     _f(run["joints"]["needle_insertion_mm"], 2), _f(run["tip_error_mm"], 3)])
    img = ins["image"]
    rep = r["meta"]["repeatability_mm"]
    lock = ins["interlock"]
    lock_text = (f"refused, as it must: <code>{html.escape(lock['message'])}</code>" if lock["refused"]
                 else "<span class='bad'>NOT refused</span>")
    design = ins.get("design_probe_target_mm")
    frames, playing_s = _gif_frames(out_dir / "insertion.gif")
    return ("<h2>9. One planned insertion</h2>"
            f"<p>Target picked in the sagittal image at (u, v) = ({img['u_mm']}, {img['v_mm']}) mm with the probe at "
            f"{_f(img['probe_rotation_rad'], 4)} rad, {_f(img['probe_translation_mm'], 3)} mm (as its encoders read): "
            f"the lesion there is truly at ({', '.join(_f(c, 2) for c in ins['target_mm'])}) mm in the base frame "
            "(the twin's true probe errors)"
            + (f"; the design probe would put it at ({', '.join(_f(c, 2) for c in design)}) mm" if design else "")
            + ". Each plan maps the image point with its own probe model. Entry point "
            f"({', '.join(_f(c, 1) for c in ins['entry_mm'])}). Planned to all 8 joints, then moved on the twin: "
            "needle retracted, probe and positioner aligned, then the needle inserted.</p>"
            + _table(["plan with", "tilt", "depth from skin (mm)", "needle insertion (mm)",
                      "true tip error (mm)"], rows)
            + (f"<p>In the <i>{html.escape(r['meta']['scenario'])}</i> scenario every move lands with a random pose "
               f"error (σ = {_f(rep['top'], 2)} mm per axis on the top stage, {_f(rep['bottom'], 2)} mm on the "
               "bottom) that no calibration can remove; the calibrated model removes the systematic part, which "
               "the nominal model leaves in. Run with <code>--scenario ideal</code> to see the calibration "
               "alone.</p>" if max(rep.values()) > 0 else "")
            + f"<p>Interlock check, moving the positioner with the needle inserted: {lock_text}.</p>"
            + _figure(out_dir, "insertion_3d.png", "the calibrated plan drawn from the calibrated model: both "
                      "scissor stages (joints A, B on the discs, C, D, E, end T), the needle driver held by "
                      "the stage ends T1 and T2, the needle to the target (star) along the planned path "
                      "through the insertion point (×), the TRUS probe with its sagittal (green) and "
                      "transverse (purple) image planes; dashed: the robot before the insertion. At the "
                      "insertion plane: the required 50-mm circle, the vertical-needle reach and the "
                      "cone of needle directions reachable through the insertion point.")
            + _figure(out_dir, "insertion.gif", f"the insertion sequence as the twin moves ({frames} frames "
                      f"playing {fixed(playing_s, 1)} s, read from the file): the needle "
                      "retracted, the probe and positioner aligned with the needle out, then the needle "
                      "inserted with everything else held."))


def _files(r) -> str:
    links = []
    for group in ("data", "calibration"):
        for f in r["files"][group]:
            links.append(f"<li><a href='{html.escape(f)}'>{html.escape(f)}</a></li>")
    links.append("<li><a href='results.json'>results.json</a> — every number in this report</li>")
    t = r["timing_s"]
    timing = ", ".join(f"{k.replace('_', ' ')} {fixed(v, 2)} s" for k, v in t.items())
    return ("<h2>Files</h2><ul>" + "".join(links) + "</ul>"
            f"<p>Timing of this run: {html.escape(timing)}.</p>")
