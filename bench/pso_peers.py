"""Our PSO against pyswarms' GlobalBestPSO and scipy's vectorised differential evolution.

Run: ``pip install -e '.[bench]'; python bench/pso_peers.py [--seeds N]``. Same swarm size (28),
iterations (300), coefficients (ω 0.7298, c1 = c2 = 1.49618), velocity clamp (0.2 of the box)
and reflective bounds for both PSOs, all three working on the unit box mapped onto each
problem's bounds. Objectives: the stage calibration fitness (eq. 7) on a `paper`-scenario
twin data set, Rastrigin and Rosenbrock in 7 dimensions. Goal (issue 7): our PSO ≥ 2×
pyswarms' evaluations per second at equal or better final fitness.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _record import record  # noqa: E402

from scipy.optimize import differential_evolution  # noqa: E402

from trusbot.calibration import PSOOptions, StageFitness, pso, stage_bounds  # noqa: E402
from trusbot.twin import VirtualRobot, run_stage_protocol, single_stage_protocol  # noqa: E402

N_PARTICLES, ITERS, DIM = 28, 300, 7
W, C = 0.7298, 1.49618


def rastrigin(X):
    return 10 * X.shape[1] + np.sum(X**2 - 10 * np.cos(2 * np.pi * X), axis=1)


def rosenbrock(X):
    return np.sum(100 * (X[:, 1:] - X[:, :-1] ** 2) ** 2 + (1 - X[:, :-1]) ** 2, axis=1)


def problems():
    robot = VirtualRobot(scenario="paper", rng=2)
    fitness = StageFitness(run_stage_protocol(robot, "top", single_stage_protocol()))
    lo, hi = stage_bounds()
    return {
        "stage fitness (eq. 7, 288 poses)": (fitness, lo, hi),
        "Rastrigin 7-D": (rastrigin, np.full(DIM, -5.12), np.full(DIM, 5.12)),
        "Rosenbrock 7-D": (rosenbrock, np.full(DIM, -5.0), np.full(DIM, 10.0)),
    }


def on_unit_box(f, lo, hi):
    width = hi - lo
    return lambda U: f(lo + U * width)


def run_ours(f, seed):
    opts = PSOOptions(n_particles=N_PARTICLES, max_iter=ITERS, inertia=W, cognitive=C, social=C,
                      vmax_fraction=0.2, patience=ITERS + 1)
    t0 = time.perf_counter()
    res = pso(f, (np.zeros(DIM), np.ones(DIM)), options=opts, rng=seed)
    return res.fun, res.nfev, time.perf_counter() - t0


def run_pyswarms(f, seed):
    import pyswarms as ps
    np.random.seed(seed)  # pyswarms draws from numpy's global generator
    opt = ps.single.GlobalBestPSO(n_particles=N_PARTICLES, dimensions=DIM,
                                  options={"c1": C, "c2": C, "w": W},
                                  bounds=(np.zeros(DIM), np.ones(DIM)), velocity_clamp=(-0.2, 0.2),
                                  bh_strategy="reflective")
    t0 = time.perf_counter()
    cost, _ = opt.optimize(lambda X: np.where(np.isfinite(v := f(X)), v, np.inf), iters=ITERS,
                           verbose=False)
    return cost, N_PARTICLES * ITERS, time.perf_counter() - t0


def run_de(f, seed):
    t0 = time.perf_counter()
    res = differential_evolution(lambda U: np.where(np.isfinite(v := f(U.T)), v, np.inf),
                                 [(0.0, 1.0)] * DIM, popsize=N_PARTICLES // DIM, maxiter=ITERS,
                                 tol=0, atol=0, polish=False, vectorized=True, updating="deferred",
                                 seed=seed)
    return res.fun, res.nfev, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    args = ap.parse_args()
    logging.getLogger("pyswarms").setLevel(logging.ERROR)
    runners = {"ours": run_ours, "pyswarms GlobalBestPSO": run_pyswarms, "scipy DE (vectorised)": run_de}
    body = (f"Swarm {N_PARTICLES}, {ITERS} iterations, {args.seeds} seeds per cell, all in this one run. "
            "Evaluations per second = fitness evaluations / wall time of the whole optimisation "
            "(our PSO makes one extra swarm call for the initial swarm). Ratios are to ours.\n\n"
            "| objective | optimiser | evaluations/s | × ours | final fitness median | worst | "
            "median ÷ ours |\n|---|---|---|---|---|---|---|\n")
    verdict = []
    for name, (f, lo, hi) in problems().items():
        g = on_unit_box(f, lo, hi)
        stats = {}
        for label, run in runners.items():
            out = np.array([run(g, seed) for seed in range(args.seeds)])
            stats[label] = (out[:, 1].sum() / out[:, 2].sum(), np.median(out[:, 0]), np.max(out[:, 0]))
        base = stats["ours"]
        for label, (eps, med, worst) in stats.items():
            body += (f"| {name} | {label} | {eps:.3g} | {eps / base[0]:.2f} | {med:.4g} | {worst:.4g} | "
                     f"{med / base[1] if base[1] else float('nan'):.3g} |\n")
        ps_eps, ps_med = stats["pyswarms GlobalBestPSO"][0], stats["pyswarms GlobalBestPSO"][1]
        verdict.append(f"{name}: ours {base[0] / ps_eps:.1f}× pyswarms' evaluations/s, median fitness "
                       f"{'equal or better' if base[1] <= ps_med * (1 + 1e-9) else 'WORSE'} "
                       f"({base[1]:.4g} vs {ps_med:.4g})")
    body += "\nGoal (ours ≥ 2× pyswarms' evaluations/s at equal or better fitness):\n\n"
    body += "\n".join(f"- {v}" for v in verdict) + "\n"
    record("PSO against peers", f"python bench/pso_peers.py --seeds {args.seeds}", body)


if __name__ == "__main__":
    main()
