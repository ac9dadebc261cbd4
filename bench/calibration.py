"""Calibration methods on the 288-pose protocol: solver time and held-out accuracy.

Run: ``python bench/calibration.py [--seeds N]``. For N twin robots (the paper's
Table 5 truth, new tracker noise and homing each time) and both scenarios, every
method calibrates the top stage; we record solver seconds, the RMS error of the
calibrated model against the true one at 400 held-out poses, the largest length
error, and (ideal data) the spread of MAP's parameters against the Cramér–Rao bound
sqrt(diag(σ² (JᵀJ)⁻¹)) at the truth. Targets (issue 4): InfoPSO ≤ 1 s, LM and MAP
≤ 50 ms per stage, MAP's parameter errors within 1.2× the Cramér–Rao bound.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _record import record  # noqa: E402

from trusbot import StageErrors  # noqa: E402
from trusbot.calibration import METHODS, StageFitness, calibrate_stage
from trusbot.calibration.least_squares import fit_lm  # noqa: E402
from trusbot.kinematics import stage_fk, stage_jacobian_errors  # noqa: E402
from trusbot.twin import VirtualRobot, run_stage_protocol, single_stage_protocol  # noqa: E402


OLD_LM = "lm, tolerances 1e-12 (before)"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=40)
    args = ap.parse_args()
    rng = np.random.default_rng(99)
    th1 = rng.uniform(-np.pi, np.pi, 400)
    held = np.stack([th1, th1 + rng.uniform(np.radians(32.5), np.radians(44.0), 400)], axis=-1)
    protocol = single_stage_protocol()
    out = {}
    map_errors, jac_at_truth = [], None
    for scenario in ("ideal", "paper"):
        rows = {m: {"sec": [], "held": [], "maxlen": []} for m in (*METHODS, OLD_LM)}
        for seed in range(args.seeds):
            robot = VirtualRobot(scenario=scenario, rng=1000 + seed)
            data = run_stage_protocol(robot, "top", protocol)
            truth = robot.true_calibration.top
            for m in (*METHODS, OLD_LM):
                if m == OLD_LM:  # the stopping rule before issue 14, on the same data
                    fit = fit_lm(StageFitness(data), ftol=1e-12, xtol=1e-12, gtol=1e-12)
                    params, seconds = StageErrors.from_array(fit.x), fit.seconds
                else:
                    res = calibrate_stage(data, m, rng=seed)
                    params, seconds = res.parameters, res.seconds
                d = stage_fk(held, errors=params) - stage_fk(held, errors=truth)
                rows[m]["sec"].append(seconds)
                rows[m]["held"].append(np.sqrt(np.mean(np.sum(d**2, -1))))
                rows[m]["maxlen"].append(params.max_length_error_mm())
                if scenario == "ideal" and m == "map":
                    map_errors.append(res.parameters.as_array() - truth.as_array())
                    if jac_at_truth is None:
                        jac_at_truth = stage_jacobian_errors(data.joints, errors=truth).reshape(-1, 7)
        out[scenario] = rows
    body = ""
    for scenario, rows in out.items():
        body += (f"\n### {scenario} scenario, top stage, {args.seeds} seeds\n\n"
                 "| method | solver s (median) | solver s (max) | held-out RMS mm (mean) | (worst) | "
                 "runs with a length error > 5 mm |\n|---|---|---|---|---|---|\n")
        for m, r in rows.items():
            body += (f"| {m} | {np.median(r['sec']):.4f} | {np.max(r['sec']):.4f} | {np.mean(r['held']):.4f} | "
                     f"{np.max(r['held']):.4f} | {np.mean(np.array(r['maxlen']) > 5):.0%} |\n")
    crb = np.sqrt(np.diag(0.015**2 * np.linalg.inv(jac_at_truth.T @ jac_at_truth)))
    rms = np.sqrt(np.mean(np.square(map_errors), axis=0))
    body += ("\n### MAP parameter errors against the Cramér–Rao bound (ideal data)\n\n"
             "RMS over seeds of (MAP − truth), and the unbiased bound σ·sqrt(diag((JᵀJ)⁻¹)) at σ = 0.015 mm. "
             "MAP may beat the bound where its prior adds information.\n\n"
             f"The ratio's own sampling uncertainty with {args.seeds} seeds is about ±{1 / np.sqrt(2 * args.seeds):.0%}.\n\n"
             "| parameter | RMS error | CRB std | ratio |\n|---|---|---|---|\n")
    for n, a, b in zip(StageErrors.NAMES, rms, crb):
        body += f"| {n} | {a:.3g} | {b:.3g} | {a / b:.2f} |\n"
    info = np.max(out["ideal"]["infopso"]["sec"] + out["paper"]["infopso"]["sec"])
    lsmax = max(np.max(out[s][m]["sec"]) for s in out for m in ("lm", "map"))
    body += (f"\nTargets: InfoPSO ≤ 1 s (worst {info:.3f} s: {'met' if info <= 1 else 'NOT met'}); "
             f"LM and MAP ≤ 50 ms (worst {lsmax * 1e3:.1f} ms: {'met' if lsmax <= 0.05 else 'NOT met'}); "
             f"MAP within 1.2× CRB (largest ratio {np.max(rms / crb):.2f}: "
             f"{'met' if np.max(rms / crb) <= 1.2 else 'NOT met'}).\n")
    body += ("\nLM stopping rule (least_squares.py: x_scale = tolerances, ftol = xtol = 1e-6) against the "
             "tolerances of 1e-12 used before, same data:\n\n")
    for scenario in out:
        new_lm, old_lm = out[scenario]["lm"], out[scenario][OLD_LM]
        diff = np.array(new_lm["held"]) - np.array(old_lm["held"])
        body += (f"- {scenario}: held-out RMS mean {np.mean(new_lm['held']):.5f} vs {np.mean(old_lm['held']):.5f} mm, "
                 f"worst {np.max(new_lm['held']):.5f} vs {np.max(old_lm['held']):.5f} mm, per seed new − old "
                 f"from {diff.min():+.5f} to {diff.max():+.5f} mm; solver worst {np.max(new_lm['sec']) * 1e3:.1f} vs "
                 f"{np.max(old_lm['sec']) * 1e3:.1f} ms; median length error {np.median(new_lm['maxlen']):.3g} vs "
                 f"{np.median(old_lm['maxlen']):.3g} mm\n")
    record("Calibration methods", f"python bench/calibration.py --seeds {args.seeds}", body)


if __name__ == "__main__":
    main()
