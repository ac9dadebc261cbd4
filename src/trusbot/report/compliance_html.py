"""The report's section on the load: kinematic against compliance model, the replicates, the choice.

From the demo's ``results["compliance"]`` (:func:`trusbot.report.compliance.run_compliance_study`):
per scenario (``paper``, ``paper-load``) and stage, the average error each model leaves, the pure
error and the lack of fit of the replicates, the cross-validation table and its choice; the
verification at z = −140 and −200 mm beside the paper's 0.963 and 1.846 mm; what the paper's data
can and cannot tell. Every number comes from the results.
"""

from __future__ import annotations

import html

from .. import paper
from .numbers import fixed

__all__ = ["compliance_section"]

_MODELS = ("kinematic", "compliance", "auto")


def _mm(v) -> str:
    return "–" if v is None else fixed(v)


def _stage_table(sc: dict) -> str:
    rows = []
    for s in ("top", "bottom"):
        table = paper.STAGE_TABLES[s]
        for m in _MODELS:
            r = sc["stages"][m][s]
            lof = r["lack_of_fit"]
            pe = _mm(None if lof is None else sum(v * v for v in lof["pure_error_mm"]) ** 0.5)
            p = "–" if lof is None else ("&lt; 1e-6" if lof["lack_of_fit_p"] < 1e-6 else f"{lof['lack_of_fit_p']:.2g}")
            comp = r["compliance"]
            load = "–" if comp is None else f"{fixed(comp['load_direction_deg'], 0)}°"
            rows.append(f"<tr><td class='l'>{s}</td><td class='l'>{m} → {html.escape(r['model'])}</td>"
                        f"<td>{_mm(r['initial_error_mm'])}</td><td>{_mm(r['average_error_mm'])}</td>"
                        f"<td>{pe}</td><td>{p}</td><td>{load}</td></tr>")
        rows.append(f"<tr class='paper'><td class='l'>{s}</td><td class='l'>paper (InfoPSO)</td>"
                    f"<td>{_mm(table['initial']['average_error_mm'])}</td>"
                    f"<td>{_mm(table['infopso']['average_error_mm'])}</td><td>not published</td>"
                    "<td>–</td><td>–</td></tr>")
    return ("<table><tr><th>stage</th><th>model asked → used</th><th>before (mm)</th><th>after (mm)</th>"
            "<th>pure error (mm)</th><th>lack of fit p</th><th>load direction</th></tr>"
            + "".join(rows) + "</table>")


def _cv_table(sc: dict) -> str:
    rows = []
    for s in ("top", "bottom"):
        cv = sc["stages"]["auto"][s].get("cross_validation")
        if cv is None:
            continue
        rows.append(f"<tr><td class='l'>{s}</td>"
                    + "".join(f"<td>{fixed(cv['held_out_rms_mm'][m])} ± {fixed(cv['spread_mm'][m])}</td>"
                              for m in ("kinematic", "compliance"))
                    + f"<td>{fixed(cv['improvement_mm'])}</td><td>{fixed(cv['threshold_mm'])}</td>"
                    f"<td class='l'>{html.escape(cv['chosen'])}</td></tr>")
    cv = sc["assembly"]["auto"].get("cross_validation")
    if cv is not None:
        rows.append("<tr><td class='l'>assembly (tip)</td>"
                    + "".join(f"<td>{fixed(cv['held_out_rms_mm'][m])} ± {fixed(cv['spread_mm'][m])}</td>"
                              for m in ("kinematic", "compliance"))
                    + f"<td>{fixed(cv['improvement_mm'])}</td><td>{fixed(cv['threshold_mm'])}</td>"
                    f"<td class='l'>{html.escape(cv['chosen'])}</td></tr>")
    return ("<table><tr><th>step</th><th>kinematic held-out rms ± fold sd (mm)</th>"
            "<th>compliance held-out rms ± fold sd (mm)</th><th>gain per fold (mm)</th>"
            "<th>needed (mm)</th><th>chosen</th></tr>" + "".join(rows) + "</table>")


def _verification_table(study: dict) -> str:
    rows = []
    p = paper.FIG18["modified_error_mm"]
    for scenario, sc in study.items():
        for m in _MODELS:
            v = sc["verification"][m]
            rows.append(f"<tr><td class='l'>{html.escape(scenario)}</td><td class='l'>{m}</td>"
                        + "".join(f"<td>{fixed(e)}</td>" for e in v["modified_error_mm"]) + "</tr>")
    rows.append("<tr class='paper'><td class='l'>paper</td><td class='l'>kinematic (InfoPSO)</td>"
                + "".join(f"<td>{fixed(e)}</td>" for e in p) + "</tr>")
    return ("<table><tr><th>scenario</th><th>model</th><th>z = −140 mm</th><th>z = −200 mm</th></tr>"
            + "".join(rows) + "</table>")


def _radius_table(study: dict) -> str:
    """Fig. 19's question: is the kinematic fit worst near the hinged circle's centre?"""
    first = next(iter(study.values()))["by_radius"]["top"]["bins_mm"]
    head = "".join(f"<th>{a:g}–{b:g} mm</th>" for a, b in first)
    rows = []
    for scenario, sc in study.items():
        for s in ("top", "bottom"):
            cells = "".join(f"<td>{_mm(v)}</td>" for v in sc["by_radius"][s]["mean_error_mm"])
            rows.append(f"<tr><td class='l'>{html.escape(scenario)}</td><td class='l'>{s}</td>{cells}</tr>")
    return ("<table><tr><th>scenario</th><th>stage</th>" + head + "</tr>" + "".join(rows) + "</table>")


def _centre_ratios(study: dict) -> str:
    """"1.0× its outermost bin's on paper and 2.6× on paper-load", from the results."""
    items = []
    for scenario, sc in study.items():
        means = [v for v in sc["by_radius"]["top"]["mean_error_mm"] if v is not None]
        if len(means) >= 2 and means[-1] > 0:
            items.append(f"{means[0] / means[-1]:.1f}× its outermost bin's on {html.escape(scenario)}")
    return " and ".join(items) or "not available"


def _words(study: dict) -> str:
    items = []
    for scenario, sc in study.items():
        for s in ("top", "bottom"):
            lof = sc["stages"]["kinematic"][s]["lack_of_fit"]
            if lof is not None:
                items.append(f"<li><b>{html.escape(scenario)}, {s} stage, kinematic fit</b>: "
                             f"{html.escape(lof['summary'])}.</li>")
    return "<ul>" + "".join(items) + "</ul>"


def compliance_section(r: dict, figure_html: str | None = None) -> str:
    """HTML of the load section (empty when the demo did not run the study)."""
    study = r.get("compliance")
    if not study:
        return ""
    parts = ["<h2>The load: kinematic against compliance model</h2>",
             "<p>The paper leaves its top stage 1.50 mm off after calibration and names the cause it did not "
             "model: the needle driver's weight (§5). Two twins tell that story two ways, each with Tables 2–3's "
             "error sizes (within 25 %): <b>paper</b> explains the residual by a 1.0-mm (top) and 0.65-mm "
             "(bottom) random pose repeatability with a small cube-law sag; <b>paper-load</b> by the drive "
             "trains twisting under the load (at −70°: a robot standing tilted) with a 0.1-mm repeatability. "
             "Each is calibrated by MAP with the paper's kinematic model, with the load's compliance "
             "(virtual-joint elastostatics at the two disc drives, the load's direction identified), and by "
             "<i>auto</i>, which takes the compliance model only when grouped 5-fold cross-validation says it "
             "predicts held-out poses better by more than the fold-to-fold noise and by 2 %.</p>"]
    for scenario, sc in study.items():
        parts.append(f"<h3>{html.escape(scenario)}: stages</h3>")
        parts.append(_stage_table(sc))
        parts.append(f"<h3>{html.escape(scenario)}: cross-validation (grouped by commanded pose)</h3>")
        parts.append(_cv_table(sc))
    parts.append("<h3>Verification: mean tip error at the two planes (mm)</h3>")
    parts.append(_verification_table(study))
    parts.append("<h3>Fig. 19's question: the kinematic fit's mean error by distance from the hinged "
                 "circle's centre (mm)</h3>")
    parts.append(_radius_table(study))
    parts.append("<h3>Pure error and lack of fit from the replicates</h3>")
    parts.append(_words(study))
    parts.append("<p><b>Which story do the paper's data support?</b> Both twins reproduce the paper's published "
                 "averages, so those cannot tell. The replicates would: the protocol repeats every pose three "
                 "times, and a residual that is mostly repeatability (the <i>paper</i> twin: lack of fit not "
                 "significant) calls for no better model, while one that is mostly systematic (the "
                 "<i>paper-load</i> twin: p &lt; 1e-6) does. The paper does not publish its replicates, so from "
                 "its numbers alone the question stays open; its Fig. 19 (the top stage worse near the hinged "
                 "circle's centre, where the scissor closes and the drives' compliance matters most) and its "
                 "own remark on gravity lean towards the load. In the table above the top stage's error within "
                 "10 mm of the centre is " + _centre_ratios(study) + ".</p>")
    if figure_html:
        parts.append(figure_html)
    return "\n".join(parts)
