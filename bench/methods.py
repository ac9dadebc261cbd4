"""Methods study and pose design: which calibration gives the most accurate robot, from how many poses.

Run: ``python bench/methods.py [--robots N] [--design-robots M] [--part all|methods|design]``
(defaults 50 and 300; about 15 min on 2 cores, almost all of it part 1).

Part 1 — methods. N twin robots whose true errors are drawn uniformly within the
manufacturing tolerances (stages and assembly), in the ``ideal`` and ``paper`` scenarios,
each measured with the paper's protocols (288 poses per stage, 141 assembly pairs, 100
verification pairs). Every method runs the paper's two steps (stages, then assembly):
InfoPSO, traditional PSO, LM, MAP, and scipy's differential evolution (DE) on the same
fitness and box. Reported: held-out tip error at z = −140 and −200 mm (verification poses),
RMS parameter error against the truth, the fraction of runs with a stage length error
> 5 mm, on ideal data the spread of each stage parameter against its Cramér–Rao bound,
and solver time.

Part 2 — pose design. Held-out error = RMS over a grid of the stage's whole joint
workspace of (calibrated model − true deterministic position; in the paper scenario that
includes the load sag). MAP fits. Ideal data: I-optimal designed poses against the same
number of random poses at N = 20, 40, 60 (goal ≥ 10 % lower). Paper data: designed poses
(σ = 1 mm) at growing N against the 288-pose protocol (goal: within 10 % by N ≤ 60).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _record import record  # noqa: E402

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from scipy.optimize import differential_evolution  # noqa: E402

from trusbot import AssemblyErrors, Calibration, StageErrors, TrusbotError  # noqa: E402
from trusbot.calibration import (AssemblyFitness, CalibrationResult, ManufacturingTolerances,  # noqa: E402
                                 StageFitness, assembly_bounds, average_error_mm, calibrate_assembly,
                                 calibrate_stage, calibration_from_results, stage_bounds, verify)
from trusbot.calibration.design import candidate_joints, design_poses  # noqa: E402
from trusbot.kinematics import stage_fk, stage_ik, stage_jacobian_errors  # noqa: E402
from trusbot.twin import (StageProtocol, VirtualRobot, assembly_protocol, run_assembly_protocol,  # noqa: E402
                          run_stage_protocol, single_stage_protocol, verification_protocol)

METHODS = ("infopso", "pso", "lm", "map", "de")
TOL = ManufacturingTolerances()


def random_truth(rng) -> Calibration:
    s = TOL.stage_sd()
    a = TOL.assembly_sd()
    return Calibration(StageErrors.from_array(rng.uniform(-s, s)), StageErrors.from_array(rng.uniform(-s, s)),
                       AssemblyErrors.from_array(rng.uniform(-a, a)))


def _de(fitness, bounds, seed, cls, method_name):
    t0 = time.perf_counter()
    res = differential_evolution(lambda X: fitness(X.T), list(zip(*bounds)), popsize=10, maxiter=150,
                                 tol=1e-10, polish=False, vectorized=True, updating="deferred", seed=seed)
    f0 = float(fitness(np.zeros((1, len(bounds[0]))))[0])
    return CalibrationResult(x=res.x, fun=float(res.fun), nfev=int(res.nfev), nit=int(res.nit),
                             success=bool(res.success), message=str(res.message), method=method_name,
                             parameters=cls.from_array(res.x), initial_error_mm=average_error_mm(f0),
                             average_error_mm=average_error_mm(res.fun), seconds=time.perf_counter() - t0)


def two_step(method, top, bottom, asm, seed):
    if method == "de":
        rt = _de(StageFitness(top), stage_bounds(), seed, StageErrors, "de")
        rb = _de(StageFitness(bottom), stage_bounds(), seed + 1, StageErrors, "de")
        stages = calibration_from_results(rt, rb)
        ra = _de(AssemblyFitness(asm, stages=stages), assembly_bounds(), seed + 2, AssemblyErrors, "de")
    else:
        rt = calibrate_stage(top, method, rng=seed)
        rb = calibrate_stage(bottom, method, rng=seed + 1)
        ra = calibrate_assembly(asm, calibration_from_results(rt, rb), method, rng=seed + 2)
    return calibration_from_results(rt, rb, ra), rt.seconds + rb.seconds + ra.seconds, (rt, rb)


def one_robot(scenario: str, i: int, truth: Calibration):
    """Every method on robot i of a scenario: its rows and (ideal data) the stages' Cramér–Rao bounds."""
    robot = VirtualRobot(truth=truth, scenario=scenario, rng=5000 + i)
    top = run_stage_protocol(robot, "top", single_stage_protocol())
    bottom = run_stage_protocol(robot, "bottom", single_stage_protocol())
    asm = run_assembly_protocol(robot, assembly_protocol())
    ver = run_assembly_protocol(robot, verification_protocol())
    true = robot.true_calibration
    crb = []
    if scenario == "ideal":
        for stage, data in (("top", top), ("bottom", bottom)):
            J = stage_jacobian_errors(data.joints, errors=true.stage(stage)).reshape(-1, 7)
            crb.append(np.sqrt(np.diag(0.015**2 * np.linalg.inv(J.T @ J))))
    rows = {}
    for m in METHODS:
        try:
            cal, sec, (rt, rb) = two_step(m, top, bottom, asm, seed=i)
            v = verify(ver, cal)
        except TrusbotError as exc:  # the stage model is undefined at the assembly poses
            print(f"{scenario} robot {i}: {m} failed: {exc}", file=sys.stderr)
            rows[m] = None
            continue
        rows[m] = {"e140": v.modified_error_mm[0], "e200": v.modified_error_mm[1],
                   "perr": np.concatenate([cal.top.as_array() - true.top.as_array(),
                                           cal.bottom.as_array() - true.bottom.as_array()]),
                   "aerr": cal.assembly.as_array() - true.assembly.as_array(),
                   "unphys": not (rt.physical and rb.physical), "sec": sec}
    return rows, crb


def _one_robot_job(job):
    return one_robot(*job)


def part_methods(n_robots: int, jobs: int = 1):
    """The methods on n_robots per scenario; robots run in ``jobs`` processes (same results)."""
    work = []
    for scenario in ("ideal", "paper"):
        rng = np.random.default_rng(2024 if scenario == "ideal" else 2025)
        work += [(scenario, i, random_truth(rng)) for i in range(n_robots)]
    if jobs > 1:
        from concurrent.futures import ProcessPoolExecutor
        with ProcessPoolExecutor(jobs) as pool:
            done = list(pool.map(_one_robot_job, work, chunksize=2))
    else:
        done = [one_robot(*job) for job in work]
    out = {}
    crb = []
    for (scenario, i, _), (robot_rows, robot_crb) in zip(work, done):
        rows = out.setdefault(scenario, {m: {"e140": [], "e200": [], "perr": [], "aerr": [], "unphys": [],
                                             "sec": []} for m in METHODS})
        crb += robot_crb
        for m, row in robot_rows.items():
            if row is None:
                rows[m]["failed"] = rows[m].get("failed", 0) + 1
                continue
            for key, value in row.items():
                rows[m][key].append(value)
    return out, np.mean(crb, axis=0)

def heldout_reference():
    return candidate_joints(theta_step_deg=7.0, delta_step_deg=1.7)


def deterministic_truth(robot, stage, joints):
    errors = robot.true_calibration.stage(stage)
    geometry = robot.geometry.stage(stage)
    p = stage_fk(joints, geometry, errors)
    phys = joints + [errors.dtheta1, errors.dtheta2]
    return p + robot.scenario.stage(stage).sag_offset(phys, geometry, errors)


APPROACH_RAD = np.radians(2.0)  # design-poses' default: every pose approached turning forwards


def fit_and_score(robot, stage, joints, held, approach_rad=0.0):
    data = run_stage_protocol(robot, stage, StageProtocol(stage_fk(joints), {}, joints=joints,
                                                          approach_rad=approach_rad))
    res = calibrate_stage(data, "map")
    d = stage_fk(held, errors=res.parameters) - deterministic_truth(robot, stage, held)
    return float(np.sqrt(np.mean(np.sum(d**2, -1))))


def part_design(n_robots: int):
    held = heldout_reference()
    cand = candidate_joints()
    radial = stage_ik(single_stage_protocol().points, branch="negative").joints
    ideal = {}
    rng = np.random.default_rng(7)
    for n in (20, 40, 60):
        design = design_poses(n).joints
        e_d, e_r = [], []
        for i in range(n_robots):
            truth = random_truth(rng)
            e_d.append(fit_and_score(VirtualRobot(truth=truth, scenario="ideal", rng=9000 + i), "top", design, held))
            pick = cand[rng.choice(len(cand), n, replace=False)]
            e_r.append(fit_and_score(VirtualRobot(truth=truth, scenario="ideal", rng=9000 + i), "top", pick, held))
        ideal[n] = (np.mean(e_d), np.mean(e_r), np.median(np.array(e_d) / np.array(e_r)))
    paper = {}
    rng = np.random.default_rng(8)
    truths = [random_truth(rng) for _ in range(n_robots)]
    def score(joints, approach):
        return np.mean([fit_and_score(VirtualRobot(truth=t, scenario="paper", rng=9500 + i), "top",
                                      joints, held, approach) for i, t in enumerate(truths)])
    paper["288"] = score(radial, 0.0)
    paper["288 unidirectional"] = score(radial, APPROACH_RAD)
    for n in (10, 20, 30, 40, 50, 60, 80, 100):
        paper[n] = score(design_poses(n, sigma_mm=1.0, joint_sigma_rad=0.002).joints, APPROACH_RAD)
    return ideal, paper


def figure(results, path):
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), constrained_layout=True)
    for ax, scenario in zip(axes[:2], ("ideal", "paper")):
        data = [results[scenario][m]["e200"] for m in METHODS]
        ax.boxplot(data, tick_labels=METHODS)
        ax.set_yscale("log")
        ax.set_title(f"{scenario}: held-out tip error at z = −200 mm", fontsize=10)
        ax.set_ylabel("mean error over 100 verification poses (mm)")
        ax.grid(alpha=0.3, axis="y")
    x = np.arange(len(METHODS))
    for k, scenario in enumerate(("ideal", "paper")):
        axes[2].bar(x + (k - 0.5) * 0.38, [100 * np.mean(results[scenario][m]["unphys"]) for m in METHODS],
                    0.38, label=scenario)
    axes[2].set_xticks(x, METHODS)
    axes[2].set_ylabel("runs with a stage length error > 5 mm (%)")
    axes[2].legend()
    axes[2].grid(alpha=0.3, axis="y")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robots", type=int, default=50)
    ap.add_argument("--part", choices=("all", "methods", "design"), default="all")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                    help="processes for the methods part (the robots are independent; results are the same)")
    ap.add_argument("--design-robots", type=int, default=300,
                    help="robots per cell of the pose-design part (cheap: MAP fits only)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    if args.part != "design":
        methods_section(args)
    if args.part != "methods":
        design_section(args, t0)


def methods_section(args) -> None:
    t0 = time.perf_counter()
    results, crb = part_methods(args.robots, args.jobs)
    seconds = time.perf_counter() - t0
    figure(results, Path(__file__).with_name("methods.png"))
    names = [f"{s}.{n}" for s in ("top", "bottom") for n in StageErrors.NAMES]
    body = (f"{args.robots} robots per scenario, true errors uniform within the tolerances "
            f"({', '.join(f'{k} ±{v:g}' for k, v in TOL.stage_dict().items())}; assembly xy ±1, z ±5 mm). "
            "Figure: `bench/methods.png`.\n")
    for scenario, rows in results.items():
        body += (f"\n### {scenario} scenario\n\n| method | tip error z=−140 mean (mm) | z=−200 mean | z=−200 worst | "
                 "stage parameter RMS error (lengths, mm) | assembly RMS error (mm) | unphysical runs | "
                 "solver s (median, both steps) | runs that failed |\n|---|---|---|---|---|---|---|---|---|\n")
        for m, r in rows.items():
            perr = np.array(r["perr"])
            lengths = np.sqrt(np.mean(perr[:, [2, 3, 4, 9, 10, 11]] ** 2))
            body += (f"| {m} | {np.mean(r['e140']):.4f} | {np.mean(r['e200']):.4f} | {np.max(r['e200']):.4f} | "
                     f"{lengths:.3g} | {np.sqrt(np.mean(np.square(r['aerr']))):.3g} | "
                     f"{100 * np.mean(r['unphys']):.0f} % | {np.median(r['sec']):.3f} | {r.get('failed', 0)} |\n")
    body += ("\n### Spread of each stage parameter against its Cramér–Rao bound (ideal data)\n\n"
             "std over robots of (estimate − truth) ÷ the mean CRB σ·sqrt(diag((JᵀJ)⁻¹)), σ = 0.015 mm. "
             f"Sampling uncertainty of a ratio with {args.robots} robots ≈ ±{1 / np.sqrt(2 * args.robots):.0%}. "
             "Below 1: the method's prior (MAP) or its early stopping (InfoPSO) adds information and bias.\n\n"
             "| method | " + " | ".join(n.split(".")[1] for n in names[:7]) + " |\n|---|" + "---|" * 7 + "\n")
    for m, r in results["ideal"].items():
        perr = np.array(r["perr"])
        ratio = np.std(perr, axis=0) / np.concatenate([crb, crb])
        both = 0.5 * (ratio[:7] + ratio[7:])
        body += f"| {m} | " + " | ".join(f"{v:.2f}" for v in both) + " |\n"
    body += (f"\nThis part: {seconds:.0f} s on {args.jobs} processes (target ≤ 300 s: "
             f"{'met' if seconds <= 300 else 'NOT met'}).\n")
    record("Methods study", f"python bench/methods.py --robots {args.robots} --part methods --jobs {args.jobs}",
           body)


def design_section(args, t0) -> None:
    ideal, paper = part_design(args.design_robots)
    body = ("Held-out error: RMS over the stage's joint workspace of (MAP-calibrated model − true "
            f"deterministic position), top stage, {args.design_robots} robots per cell; the workspace is "
            "θ1 ∈ [−180°, 180°), Δ ∈ [30.5°, 47°], both IK branches.\n\n"
            "**Ideal data — designed (I-optimal) against random poses of the same count**\n\n"
            "| N | designed (mm) | random (mm) | mean reduction | median per-robot ratio | goal ≥ 10 % |\n"
            "|---|---|---|---|---|---|\n")
    for n, (d, r, med) in ideal.items():
        body += f"| {n} | {d:.4f} | {r:.4f} | {100 * (1 - d / r):.1f} % | {med:.3f} | {'met' if d <= 0.9 * r else 'NOT met'} |\n"
    ref = paper["288"]
    body += ("\n**Paper data — designed poses against the 288-pose radial protocol**\n\n"
             "Designed with σ = 1 mm and σ_θ = 0.002 rad (design-poses --sigma-mm 1 --joint-sigma-rad 0.002) "
             "and run with every pose approached turning forwards (--approach-deg 2), which makes the "
             "backlash the same at every pose. "
             f"288-pose protocol as the paper runs it (traces alternately outwards and inwards): {ref:.4f} mm; "
             f"the same 288 poses approached unidirectionally: {paper['288 unidirectional']:.4f} mm.\n\n"
             "| N designed | held-out (mm) | ÷ 288-pose |\n|---|---|---|\n")
    first = None
    for n, v in paper.items():
        if isinstance(n, str):
            continue
        body += f"| {n} | {v:.4f} | {v / ref:.3f} |\n"
        if first is None and v <= 1.1 * ref:
            first = n
    body += (f"\nFewest designed poses within 10 % of the 288-pose protocol: "
             f"{first if first is not None else 'none up to 100'} (goal ≤ 60). This part: "
             f"{time.perf_counter() - t0:.0f} s.\n")
    record("Pose design", f"python bench/methods.py --part design --design-robots {args.design_robots}", body)


if __name__ == "__main__":
    main()
