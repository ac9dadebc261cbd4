"""The report's section on the serial parts: the probe manipulator's and the needle driver's calibrations.

Per part, from the demo's ``results["serial"]``: the protocol's size, the average error
before and after (the nominal model against the MAP one), the residual scale against the
tracker's noise, the identifiability (condition number of the identifiable set, the
parameters the data cannot determine named with what they trade with), and per parameter
the twin's true value, the one found, its posterior and prior standard deviations and
(found − true)/sd. Every number comes from the results.
"""

from __future__ import annotations

import html
import math

from .numbers import fixed, significant

__all__ = ["serial_section", "Z_FLAG"]

#: A parameter found farther than this many posterior sd from the twin's truth is flagged.
Z_FLAG = 3.0

_TITLE = {"probe": "probe manipulator (9 errors)", "needle": "needle driver (6 errors)"}
_MEASURED = {"probe": "a tracker marker on the probe", "needle": "the needle tip with the tracker"}
_REFERENCE = {
    "guide": " The tip is referred to the guide line measured at each pose (T2 and the guide point, "
             "read before the tip): the positioner's pose errors cancel, and the residual is the tracker's.",
    "positioner": " The tip is referred to T1 and T2 of the positioner's calibrated model: the positioner's "
                  "remaining pose errors enter the needle's residual.",
}


def _num(v: float, unit: str) -> str:
    # fixed point without a negative zero (report.numbers); rad and dimensionless errors to 1e-5
    return fixed(v, 5 if unit in ("rad", "1") else 4)


def _part(name: str, x: dict, tracker_sigma_mm: float) -> str:
    held = {h["parameter"]: h for h in x["held"]}
    jk = x.get("pose_jackknife_std") or {}
    rows, flagged = [], []
    for n, found in x["parameters"].items():
        unit, truth, sd, prior = x["units"][n], x["truth"][n], x["std"][n], x["prior_sd"][n]
        z = (found - truth) / sd if sd > 0 else math.inf
        if n in held:
            status = ("<span class='bad'>not identifiable</span>: its prior kept (posterior sd / prior sd "
                      f"= {held[n]['posterior_over_prior_sd']:.4f}); trades with "
                      f"{html.escape(', '.join(held[n]['trades_with']) or 'nothing else')}")
        else:
            status = "identifiable"
        zs = f"{z:+.2f}"
        if n not in held and abs(z) > Z_FLAG:
            zs = f"<span class='bad'>{zs}</span>"
            flagged.append(n)
        jk_cell = f"<td>{_num(jk[n], unit)}</td>" if jk else ""
        rows.append(f"<tr><td class='l'>{html.escape(n)} ({html.escape(unit)})</td><td>{_num(truth, unit)}</td>"
                    f"<td>{_num(found, unit)}</td><td>{_num(sd, unit)}</td>{jk_cell}<td>{_num(prior, unit)}</td>"
                    f"<td>{zs}</td><td class='l'>{status}</td></tr>")
    ident = x["identifiability"] or {}
    fitted = ident.get("identifiable_set", {})
    cond = fitted.get("condition_number")
    cond_text = significant(cond) if isinstance(cond, (int, float)) and math.isfinite(cond) else "—"
    unseen = [h["parameter"] for h in x["held"]]
    out = [f"<h3>{_TITLE.get(name, html.escape(name))}</h3>",
           f"<p>{x['n_poses']} poses measuring {_MEASURED.get(name, 'the part')}; {html.escape(x['method'])} with "
           f"the manufacturing tolerances as priors. Average error {fixed(x['initial_error_mm'])} mm with the "
           f"nominal model → {fixed(x['average_error_mm'])} mm calibrated; residual scale σ̂ = "
           f"{fixed(x['residual_sigma_mm'])} mm per axis (tracker {fixed(tracker_sigma_mm)} mm). The identifiable "
           f"set ({len(x['parameters']) - len(unseen)} of {len(x['parameters'])} errors"
           + (f", plus the marker's {len(x['nuisance'])} coordinates" if x.get("nuisance") else "")
           + f") has a tolerance-scaled condition number of {cond_text}. "
           + (f"Not identifiable from these data: {', '.join(unseen)} (exact null directions of the "
              "Jacobian): they stay at their prior, and the budget carries their prior uncertainty. "
              if unseen else "Every error is identifiable from these data. ")
           + _REFERENCE.get(x.get("reference") or "", "")
           + "</p>"]
    out.append("<table><tr><th class='l'>parameter</th><th>true (twin, after homing)</th><th>found</th>"
               "<th>posterior sd</th>" + ("<th>leave-one-pose-out sd</th>" if jk else "")
               + "<th>prior sd</th><th>(found − true)/sd</th><th class='l'>"
               "identifiability</th></tr>" + "".join(rows) + "</table>")
    if x.get("nuisance"):
        true_m = x.get("marker_true_mm")
        found = [x["nuisance"][k] for k in sorted(x["nuisance"])]
        out.append("<p>The marker (a nuisance parameter, mounted off its nominal "
                   f"({', '.join(f'{v:.1f}' for v in x['marker_nominal_mm'])}) mm): found at "
                   f"({', '.join(f'{v:.3f}' for v in found)}) mm in {{P}}"
                   + (f", truly at ({', '.join(f'{v:.3f}' for v in true_m)}) mm" if true_m else "") + ".</p>")
    if flagged:
        text = (f"{', '.join(flagged)}: found more than {Z_FLAG:g} posterior sd from the twin's truth; the "
                "posterior sd (from the residual scatter) does not cover it.")
        alt = x.get("with_true_positioner")
        if alt:
            z_alt = {n: (alt[n] - x["truth"][n]) / x["std"][n] for n in flagged}
            shown = ", ".join(f"{n} {alt[n]:.5f} ({z_alt[n]:+.2f} sd)" for n in flagged)
            text += (" The needle driver is seen through the positioner's model (T1, T2); fitted to the same "
                     f"data against the twin's true positioner instead, it gives {shown}")
            still = [n for n in flagged if abs(z_alt[n]) > Z_FLAG]
            if still:
                text += (f": {', '.join(still)} {'stays' if len(still) == 1 else 'stay'} off even then, so the "
                         "positioner's model is not the cause; "
                         "likely the positioner's pose scatter, which every depth and rotation measured at one "
                         "pose shares (the guide line of each pose is off by its own random tilt), while the "
                         "posterior treats every row as independent.")
            else:
                text += ": the calibrated positioner's remaining error, absorbed by the needle's parameters."
        if jk:
            within = [n for n in flagged if abs(x["parameters"][n] - x["truth"][n]) <= Z_FLAG * max(x["std"][n], jk[n])]
            text += (f" Against the leave-one-pose-out sd, {len(within)} of {len(flagged)} lie within {Z_FLAG:g} sd"
                     + (f" ({', '.join(within)})" if within else "") + ".")
        out.append(f"<p class='warn'>{text}</p>")
    for w in x.get("warnings", []):
        out.append(f"<p class='note'>{html.escape(w)}</p>")
    return "".join(out)


def serial_section(r: dict) -> str:
    """HTML of the section, or "" when the results hold no serial calibrations."""
    s = r.get("serial")
    if not s:
        return ""
    parts = ["<h2>8. The serial parts: probe manipulator and needle driver</h2>",
             "<p>The paper says only that these two parts \"can be calibrated by the DH method and least "
             "squares\" and gives no numbers, so their true errors in the twin are trusbot's assumption "
             "(about one manufacturing tolerance each). Both were simulated on the twin and calibrated by "
             "the library (<code>trusbot simulate|calibrate probe|needle</code> do the same from files).</p>"]
    for name in ("probe", "needle"):
        if name in s:
            parts.append(_part(name, s[name], r["meta"]["tracker_sigma_mm"]))
    return "".join(parts)
