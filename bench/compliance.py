"""The load's compliance model against the kinematic one on seeded twin data (issue 23, item 8).

Run: ``python bench/compliance.py [--sets N]``. For each scenario and N seeded data sets (the
twins of ``trusbot simulate`` with ``--seed s``: both stages on the 288-pose protocol, the
141-pair assembly protocol, the 100 verification poses), the two-step calibration (map) runs
three ways: kinematic, compliance, and ``auto`` (grouped 5-fold cross-validation per step).
Recorded per set:

- held-out stage rms: each calibrated stage against fresh poses of another protocol
  (7 traces × 5 points, a new twin seed), mm;
- the verification's mean tip error at z = −140 and −200 mm (the paper's 0.963 and 1.846);
- ``auto``'s choices, and the pure error per axis and the lack-of-fit p of the kinematic fit.

Scenarios: ``ideal`` and ``paper`` (no load effect the model has; ``paper``'s cube-law sag is
a small part of its residual), ``paper-load`` (the twin's own load law, drive springs at
equilibrium) and ``load-other`` (a law of another shape than the model's: hardening springs,
unequal drives, link bending ∝ extension², the load at −105°) so that the study does not only
fit its own generator. Targets: on the load scenarios the held-out rms ≥ 50 % below the
kinematic model's and verification at z = −200 ≤ 0.9 mm; on ``ideal`` and ``paper`` ``auto``
keeps kinematic in ≥ 95 % of stage fits, and where not predicts no worse than 2 %.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _record import record  # noqa: E402

from trusbot.calibration import calibrate_assembly, calibrate_stage, verify, with_result  # noqa: E402
from trusbot.kinematics.compliance import compliance_of, deflected_stage_fk, without_compliance  # noqa: E402
from trusbot.params import Calibration  # noqa: E402
from trusbot.protocols import assembly_protocol, single_stage_protocol, verification_protocol  # noqa: E402
from trusbot.twin.experiments import run_assembly_protocol, run_stage_protocol, simulation_twin  # noqa: E402
from trusbot.twin.scenarios import get_scenario  # noqa: E402

SCENARIOS = ("ideal", "paper", "paper-load", "load-other")
MODELS = ("kinematic", "compliance", "auto")
FRESH = single_stage_protocol(traces=7, points=5, repetitions=1)


def _stage_rms(cal: Calibration, stage: str, data) -> float:
    p = deflected_stage_fk(data.joints, errors=cal.stage(stage), compliance=compliance_of(cal, stage))
    return float(np.sqrt(np.mean(np.sum((p - data.xy_mm) ** 2, -1))))


def one_set(scenario: str, seed: int) -> dict:
    data = {s: run_stage_protocol(simulation_twin(f"stage {s}", rng=seed, scenario=scenario), s,
                                  single_stage_protocol()) for s in ("top", "bottom")}
    fresh = {s: run_stage_protocol(simulation_twin(f"stage {s}", rng=seed + 100000, scenario=scenario), s, FRESH)
             for s in ("top", "bottom")}
    asm = run_assembly_protocol(simulation_twin("assembly calibration", rng=seed, scenario=scenario), assembly_protocol())
    ver = run_assembly_protocol(simulation_twin("assembly verification", rng=seed, scenario=scenario),
                                verification_protocol())
    out: dict = {}
    for model in MODELS:
        cal = Calibration()
        row: dict = {"choice": {}}
        for s in ("top", "bottom"):
            r = calibrate_stage(data[s], "map", model=model)
            cal = with_result(cal, s, r)
            row["choice"][s] = r.model
            if model == "kinematic":
                row.setdefault("pure_error_mm", {})[s] = r.pure_error_mm
                row.setdefault("lack_of_fit_p", {})[s] = r.lack_of_fit_p
        asm_model = model if any(compliance_of(cal, s) for s in ("top", "bottom")) else "kinematic"
        ra = calibrate_assembly(asm, cal, "map", model=asm_model)
        base = cal if ra.model == "compliance" else without_compliance(cal)
        cal = with_result(base, "assembly", ra)
        row["choice"]["assembly"] = ra.model
        row["held_out"] = {s: _stage_rms(cal, s, fresh[s]) for s in ("top", "bottom")}
        v = verify(ver, cal)
        row["verify"] = [float(x) for x in v.to_dict()["modified_error_mm"]]
        out[model] = row
    return out


def _pct(x: float) -> str:
    return f"{100 * x:.0f} %"


def summarise(runs: dict, sets: dict, seconds: float) -> str:
    counts = ", ".join(f"{sc} {sets[sc]}" for sc in runs)
    lines = [f"Seeded data sets per scenario: {counts} ({seconds / 60:.0f} min on a machine shared by eight "
             "engineers; fewer sets than the 200 asked where the fits' time forced it); map for every fit; "
             "mean ± sd over sets.",
             "", "### Held-out stage rms (fresh poses) and verification (mean tip error), mm", "",
             "| scenario | model | top held-out | bottom held-out | z = −140 | z = −200 |",
             "|---|---|---|---|---|---|"]
    for sc, sets in runs.items():
        for m in MODELS:
            ht = np.array([r[m]["held_out"]["top"] for r in sets])
            hb = np.array([r[m]["held_out"]["bottom"] for r in sets])
            v = np.array([r[m]["verify"] for r in sets])
            lines.append(f"| {sc} | {m} | {ht.mean():.3f} ± {ht.std():.3f} | {hb.mean():.3f} ± {hb.std():.3f} | "
                         f"{v[:, 0].mean():.3f} ± {v[:, 0].std():.3f} | {v[:, 1].mean():.3f} ± {v[:, 1].std():.3f} |")
    lines += ["", "The paper (kinematic, its robot): 0.963 mm at z = −140, 1.846 mm at z = −200.", "",
              "### auto's choices and the replicates", "",
              "| scenario | stage fits kept kinematic | assembly kept kinematic | where auto chose compliance: "
              "held-out rms vs kinematic (worst) | pure error per axis (kinematic fit, mean), mm | "
              "kinematic fit's lack of fit p < 0.01 |",
              "|---|---|---|---|---|---|"]
    for sc, sets in runs.items():
        stage_kept = [r["auto"]["choice"][s] == "kinematic" for r in sets for s in ("top", "bottom")]
        asm_kept = [r["auto"]["choice"]["assembly"] == "kinematic" for r in sets]
        ratios = [r["auto"]["held_out"][s] / r["kinematic"]["held_out"][s] for r in sets for s in ("top", "bottom")
                  if r["auto"]["choice"][s] == "compliance"]
        worst = f"{len(ratios)} fits, ratio ≤ {max(ratios):.3f}" if ratios else "never chose it"
        pe = np.array([r["kinematic"]["pure_error_mm"][s] for r in sets for s in ("top", "bottom")], float)
        lof = np.mean([r["kinematic"]["lack_of_fit_p"][s] < 0.01 for r in sets for s in ("top", "bottom")])
        truth = [get_scenario(sc).stage(s).repeatability_mm for s in ("top", "bottom")]
        lines.append(f"| {sc} | {_pct(np.mean(stage_kept))} | {_pct(np.mean(asm_kept))} | {worst} | "
                     f"{pe.mean():.3f} (repeatability {truth[0]:g}/{truth[1]:g}; tracker 0.015) | {_pct(lof)} |")
    lines += ["", "### Targets", "", "| target | goal | measured | |", "|---|---|---|---|"]
    for sc in ("paper-load", "load-other"):
        if sc not in runs:
            continue
        sets = runs[sc]
        for s in ("top", "bottom"):
            red = 1 - np.mean([r["auto"]["held_out"][s] for r in sets]) / np.mean(
                [r["kinematic"]["held_out"][s] for r in sets])
            lines.append(f"| {sc}: {s} held-out rms below kinematic (auto) | ≥ 50 % | {_pct(red)} | "
                         f"{'met' if red >= 0.5 else '**NOT met**'} |")
        v200 = np.mean([r["auto"]["verify"][1] for r in sets])
        lines.append(f"| {sc}: verification z = −200 (auto) | ≤ 0.9 mm | {v200:.3f} mm | "
                     f"{'met' if v200 <= 0.9 else '**NOT met**'} |")
    for sc in ("ideal", "paper"):
        if sc not in runs:
            continue
        sets = runs[sc]
        kept = np.mean([r["auto"]["choice"][s] == "kinematic" for r in sets for s in ("top", "bottom")])
        lines.append(f"| {sc}: auto keeps kinematic | ≥ 95 % of stage fits | {100 * kept:.1f} % | "
                     f"{'met' if kept >= 0.95 else '**NOT met**'} |")
        ratios = [r["auto"]["held_out"][s] / r["kinematic"]["held_out"][s] for r in sets for s in ("top", "bottom")
                  if r["auto"]["choice"][s] == "compliance"]
        worst = max(ratios) if ratios else 1.0
        lines.append(f"| {sc}: where not, held-out rms vs kinematic | ≤ 1.02 | "
                     f"{worst:.3f}{'' if ratios else ' (never chosen)'} | {'met' if worst <= 1.02 else '**NOT met**'} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sets", type=int, default=200)
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    ap.add_argument("--sets-for", nargs="*", default=[], metavar="SCENARIO=N",
                    help="fewer (or more) sets for some scenarios, e.g. paper=30")
    args = ap.parse_args()
    sets = {sc: args.sets for sc in args.scenarios}
    for item in args.sets_for:
        name, n = item.split("=")
        sets[name] = int(n)
    t0 = time.perf_counter()
    runs = {}
    for sc in args.scenarios:
        runs[sc] = []
        for seed in range(sets[sc]):
            runs[sc].append(one_set(sc, seed))
            if (seed + 1) % 10 == 0:
                print(f"{sc}: {seed + 1}/{sets[sc]} sets, {time.perf_counter() - t0:.0f} s", flush=True)
    body = summarise(runs, sets, time.perf_counter() - t0)
    cmd = f"python bench/compliance.py --sets {args.sets}"
    if list(args.scenarios) != list(SCENARIOS):
        cmd += " --scenarios " + " ".join(args.scenarios)
    if args.sets_for:
        cmd += " --sets-for " + " ".join(args.sets_for)
    record("Compliance model and model choice", cmd, body)


if __name__ == "__main__":
    main()
