"""Coverage of the predicted 95 % tip-error ellipsoid over the whole chain, on twin robots.

Run: ``python bench/uncertainty.py [--robots N] [--targets K]``. For each scenario and each
kind of target, N twin robots with true errors drawn from the manufacturing tolerances (the
positioner's, the probe manipulator's and the needle driver's) and their own true
registration error go through the whole chain (stage, assembly and needle-driver MAP
calibrations on their protocols; then either needle-tip fiducials, the registration and K
targets picked in the registered 3-D image, or the probe's MAP calibration and K targets
picked in its sagittal image; planned and driven on the twin):
:func:`trusbot.twin.coverage.coverage_study`. Target: the
true tip inside the predicted 95 % ellipsoid for 93–97 % of the targets. The binomial
interval below treats targets as independent; targets of one robot share its calibration and
registration, so the per-robot spread is given too.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy import stats

sys.path.insert(0, str(Path(__file__).parent))
from _record import record  # noqa: E402

from trusbot.twin import twin_truth  # noqa: E402
from trusbot.twin.coverage import coverage_study, uncalibrated_study, uncalibrated_trial  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robots", type=int, default=200)
    ap.add_argument("--targets", type=int, default=10)
    ap.add_argument("--extra-robots", type=int, default=None,
                    help="robots of the load and unmodelled-sag rows (default --robots)")
    ap.add_argument("--ablation", action="store_true",
                    help="instead: the paper scenario's registered-image study with the model's parts "
                         "switched off one by one (the budget as it was before the serial parts, then each change)")
    ap.add_argument("--uncalibrated", action="store_true",
                    help="instead: plans with the design model (no calibration) on robots drawn from the "
                         "tolerances, the budget from the tolerances (issue 21 item 3)")
    args = ap.parse_args()
    if args.ablation:
        ablation(args)
        return
    if args.uncalibrated:
        uncalibrated(args)
        return
    k2 = stats.chi2.ppf(0.95, 3)
    body = ("| scenario | targets picked in | robots | targets | coverage of the 95 % ellipsoid | "
            "binomial 95 % interval | per-robot coverage sd | median predicted radius mm | median |error| mm | "
            "radius / median |error| | mean M² (3 if exact) | robots whose misfit test fired | mean FRE mm | "
            "robots redrawn (jammed) | seconds |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    verdicts = []
    extra = args.extra_robots or args.robots
    for scenario, kind, model, robots in (
            ("paper", "image", "kinematic", args.robots), ("paper", "sagittal", "kinematic", args.robots),
            ("paper", "base", "kinematic", args.robots), ("ideal", "image", "kinematic", args.robots),
            ("ideal", "sagittal", "kinematic", args.robots), ("ideal", "base", "kinematic", args.robots),
            ("paper-load", "base", "kinematic", extra), ("assembled-sag", "base", "kinematic", extra)):
        t0 = time.perf_counter()
        r = coverage_study(range(10_000, 10_000 + robots), scenario=scenario, n_targets=args.targets,
                           targets=kind, model=model)
        sec = time.perf_counter() - t0
        inside = r.mahalanobis2 <= k2
        n = inside.size
        lo, hi = stats.beta.ppf([0.025, 0.975], inside.sum() + 0.5, n - inside.sum() + 0.5)
        per_robot = [inside[r.robot == i].mean() for i in np.unique(r.robot)]
        fre = r.to_dict()["mean_fre_mm"]
        where = {"image": "registered 3-D image", "sagittal": "sagittal image (probe)",
                 "base": "base frame (no image)"}[kind]
        fired = sum(bool(m) for m in r.misfit)
        label = scenario if model == "kinematic" else f"{scenario} ({model} model)"
        body += (f"| {label} | {where} | {len(r.fre_mm)} | {n} | {r.coverage:.1%} | [{lo:.1%}, {hi:.1%}] | "
                 f"{np.std(per_robot):.1%} | {np.median(r.radius_95_mm):.3f} | {np.median(r.error_mm):.3f} | "
                 f"{np.median(r.radius_95_mm) / np.median(r.error_mm):.1f} | {np.mean(r.mahalanobis2):.2f} | "
                 f"{fired} | {'—' if fre is None else f'{fre:.3f}'} | {r.redrawn} | {sec:.0f} |\n")
        low, high = (0.90, 1.0) if scenario == "assembled-sag" else (0.93, 0.97)
        verdicts.append(f"{label}, {where}: {r.coverage:.1%} "
                        f"({'met' if low <= r.coverage <= high else 'NOT met'})")
    body += ("\nTarget 93–97 % (assembled-sag, an effect of a shape the model does not have: ≥ 90 % with the "
             "misfit test firing): " + "; ".join(verdicts) + ".\n")
    record("Tip-error budget coverage", f"python bench/uncertainty.py --robots {args.robots} "
           f"--targets {args.targets}" + (f" --extra-robots {extra}" if extra != args.robots else ""), body)


#: The ablation's rows: what changes from the study as it was to the full chain.
ABLATION = (
    ("positioner errors only, budget without serial parts, registration independent (as before)",
     dict(serial_errors=False, serial_in_budget=False, joint_registration=False)),
    ("positioner errors only, registration jointly with the robot (needle-tip fiducials)",
     dict(serial_errors=False, serial_in_budget=False)),
    ("probe and needle errors too, serial parts not calibrated (their tolerances in the budget)",
     dict(serial_calibration=False)),
    ("probe and needle errors too, needle driver calibrated (MAP, per-axis residual scale): the full chain",
     dict()),
)


def ablation(args) -> None:
    k2 = stats.chi2.ppf(0.95, 3)
    body = ("| paper scenario, targets in the registered 3-D image | coverage of the 95 % ellipsoid | "
            "binomial 95 % interval | mean Mahalanobis² (3 if exact) | median predicted radius mm | "
            "median |error| mm | seconds |\n|---|---|---|---|---|---|---|\n")
    for label, kw in ABLATION:
        t0 = time.perf_counter()
        r = coverage_study(range(10_000, 10_000 + args.robots), scenario="paper", n_targets=args.targets, **kw)
        inside = r.mahalanobis2 <= k2
        n = inside.size
        lo, hi = stats.beta.ppf([0.025, 0.975], inside.sum() + 0.5, n - inside.sum() + 0.5)
        body += (f"| {label} | {r.coverage:.1%} | [{lo:.1%}, {hi:.1%}] | {np.mean(r.mahalanobis2):.2f} | "
                 f"{np.median(r.radius_95_mm):.3f} | {np.median(r.error_mm):.3f} | "
                 f"{time.perf_counter() - t0:.0f} |\n")
    record("Tip-error budget coverage: ablation", f"python bench/uncertainty.py --ablation --robots "
           f"{args.robots} --targets {args.targets}", body)


def uncalibrated(args) -> None:
    """The budget of a plan made with the design model, on robots drawn from the tolerances."""
    k2 = stats.chi2.ppf(0.95, 3)
    body = ("Targets in the base frame (no registration), planned with the design model; the budget takes "
            "every part's manufacturing tolerances (trusbot.uncertainty.plan_with_budget, as `trusbot plan` "
            "without --params). Robots drawn from the tolerances (positioner, probe, needle driver); one whose "
            "stage jams inside its Δ range is drawn again (it fails commissioning).\n\n"
            "| scenario | stage prior in the budget | robots | targets | coverage of the 95 % ellipsoid | "
            "binomial 95 % interval | mean Mahalanobis² (3 if exact) | median predicted radius mm | "
            "95th percentile of true |error| mm | median |error| mm | radius / 95th percentile | robots redrawn |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    for scenario in ("ideal", "paper"):
        for label, workable in (("independent tolerances (`trusbot plan`'s)", False),
                                ("tolerances of a stage that moves through its Δ range (not used)", True)):
            r = uncalibrated_study(range(10_000, 10_000 + args.robots), scenario=scenario, n_targets=args.targets,
                                   workable_prior=workable)
            inside = r.mahalanobis2 <= k2
            n = inside.size
            lo, hi = stats.beta.ppf([0.025, 0.975], inside.sum() + 0.5, n - inside.sum() + 0.5)
            p95 = float(np.percentile(r.error_mm, 95))
            body += (f"| {scenario} | {label} | {len(r.fre_mm)} | {n} | {r.coverage:.1%} | [{lo:.1%}, {hi:.1%}] | "
                     f"{np.mean(r.mahalanobis2):.2f} | {np.median(r.radius_95_mm):.1f} | {p95:.1f} | "
                     f"{np.median(r.error_mm):.1f} | {np.median(r.radius_95_mm) / p95:.2f} | {r.redrawn} |\n")
    t = uncalibrated_trial(0, scenario="paper", truth=twin_truth(), n_targets=args.targets)
    body += (f"\nThe default twin's robot (twin_truth: the paper's Table 5 and the assumed serial errors), the same "
             f"targets: median predicted radius {np.median(t['radius_95_mm']):.1f} mm against a true |error| of "
             f"{np.median(t['error_mm']):.2f} mm (median; max {np.max(t['error_mm']):.2f}). It is no typical draw: "
             "its δr, δd1 (1.47, 0.97 and 2.19, 1.40 mm) lie along the valley where they trade against each other "
             "in ρ(Δ) (the paper's traditional PSO slid along it to δr = 59 mm at almost the same fit), so its stage "
             "ends are within ~1 mm of the design's although each length is a tolerance off.\n")
    record("Tip-error budget of an uncalibrated plan", f"python bench/uncertainty.py --uncalibrated --robots "
           f"{args.robots} --targets {args.targets}", body)


if __name__ == "__main__":
    main()
