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

from trusbot.twin.coverage import coverage_study  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robots", type=int, default=200)
    ap.add_argument("--targets", type=int, default=10)
    ap.add_argument("--ablation", action="store_true",
                    help="instead: the paper scenario's registered-image study with the model's parts "
                         "switched off one by one (the budget as it was before the serial parts, then each change)")
    args = ap.parse_args()
    if args.ablation:
        ablation(args)
        return
    k2 = stats.chi2.ppf(0.95, 3)
    body = ("| scenario | targets picked in | robots | targets | coverage of the 95 % ellipsoid | "
            "binomial 95 % interval | per-robot coverage sd | median predicted radius mm | median |error| mm | "
            "mean FRE mm | robots redrawn (jammed) | seconds |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    verdicts = []
    for scenario, kind in (("paper", "image"), ("paper", "sagittal"), ("ideal", "image"), ("ideal", "sagittal")):
        t0 = time.perf_counter()
        r = coverage_study(range(10_000, 10_000 + args.robots), scenario=scenario, n_targets=args.targets,
                           targets=kind)
        sec = time.perf_counter() - t0
        inside = r.mahalanobis2 <= k2
        n = inside.size
        lo, hi = stats.beta.ppf([0.025, 0.975], inside.sum() + 0.5, n - inside.sum() + 0.5)
        per_robot = [inside[r.robot == i].mean() for i in np.unique(r.robot)]
        fre = r.to_dict()["mean_fre_mm"]
        where = "registered 3-D image" if kind == "image" else "sagittal image (probe)"
        body += (f"| {scenario} | {where} | {len(r.fre_mm)} | {n} | {r.coverage:.1%} | [{lo:.1%}, {hi:.1%}] | "
                 f"{np.std(per_robot):.1%} | {np.median(r.radius_95_mm):.3f} | {np.median(r.error_mm):.3f} | "
                 f"{'—' if fre is None else f'{fre:.3f}'} | {r.redrawn} | {sec:.0f} |\n")
        verdicts.append(f"{scenario}, {where}: {r.coverage:.1%} "
                        f"({'met' if 0.93 <= r.coverage <= 0.97 else 'NOT met'})")
    body += "\nTarget 93–97 %: " + "; ".join(verdicts) + ".\n"
    record("Tip-error budget coverage", f"python bench/uncertainty.py --robots {args.robots} "
           f"--targets {args.targets}", body)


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


if __name__ == "__main__":
    main()
