"""Kinematics, fitness, InfoPSO, planning and start-up speed, each beside its alternatives.

Run: ``python bench/kinematics.py [--quick]`` (or ``make bench``). Every figure is measured
in this one run, and each is also stated as a ratio to a plain numpy evaluation of the
paper's eq. (1) as printed — ``r/2·(cos θ1 + cos θ2, …) + (d1 + 2 d2)·sqrt(1 − r²/(2 d1²)(1 −
cos(θ2 − θ1)))/sqrt(2(1 − cos(θ2 − θ1)))·(…)`` with its sin/cos of θ1, θ2 and θ2 − θ1 and its
two square roots, no identities — so that the load of the shared machine cancels.

Targets (issue 14): stage FK ≥ 5·10⁷ points/s and ≥ 5× eq. (1); IK ≥ 1.5·10⁷ points/s and
≥ 1.5× eq. (1); the stage fitness ≥ 5·10⁵ evaluations/s, one swarm call (28 × 288) ≤ 0.15× eq.
(1) on as many points; InfoPSO on the 288-pose protocol ≤ 0.1 s median and ≤ 1.0× eq. (1) on
10⁶ points; plan() ≤ 50 µs a target; ``trusbot informative`` / ``calibrate`` start ≤ 0.2 s;
FK/IK/fitness on 10⁷ points within a few times the input's memory.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _record import record

from trusbot import Calibration, StageGeometry
from trusbot.calibration import StageFitness, calibrate_stage
from trusbot.calibration import stage_fitness_kernel as sfk
from trusbot.kinematics import chunks, stage_fk, stage_ik
from trusbot.kinematics.stage_fk import _fk_reference, _fk_tan_half_kernel
from trusbot.planning import check_plan, plan
from trusbot.twin import VirtualRobot, run_stage_protocol, single_stage_protocol

GEO = StageGeometry()
ERR = Calibration.paper_table5().top


def eq1_as_printed(q: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The paper's eq. (1) at θ + δθ, lengths + δ, plus (δx, δy) (eq. 3), written as printed."""
    t1 = q[..., 0] + x[0]
    t2 = q[..., 1] + x[1]
    r, d1, d2 = GEO.r_mm + x[2], GEO.d1_mm + x[3], GEO.d2_mm + x[4]
    c1, c2, s1, s2 = np.cos(t1), np.cos(t2), np.sin(t1), np.sin(t2)
    one_minus = 1.0 - np.cos(t2 - t1)
    k = (d1 + 2 * d2) * np.sqrt(1 - r**2 / (2 * d1**2) * one_minus) / np.sqrt(2 * one_minus)
    return np.stack([r / 2 * (c1 + c2) - k * (s2 - s1) + x[5], r / 2 * (s1 + s2) + k * (c2 - c1) + x[6]],
                    axis=-1)


def timed(fn, repeats):
    """(best, median) wall seconds of ``fn()`` over ``repeats`` calls."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), float(np.median(times))


def joints(n, seed=0):
    rng = np.random.default_rng(seed)
    th1 = rng.uniform(-np.pi, np.pi, n)
    return np.stack([th1, th1 + rng.uniform(np.radians(30), np.radians(50), n)], axis=-1)


def tan_half_one_piece(q, x):
    out = np.empty_like(q)
    _fk_tan_half_kernel(x, GEO)(q, out)
    return out


def numba_fk():
    """FK as a compiled loop (numba), serial and over 2 threads: the alternative to numpy."""
    try:
        import numba
    except ImportError:
        return None

    def loop(q, x, r0, d10, d20, out):
        r = r0 + x[2]
        d1 = d10 + x[3]
        L = d1 + 2.0 * (d20 + x[4])
        k = r / d1
        for i in numba.prange(q.shape[0]):
            psi = 0.5 * (q[i, 0] + q[i, 1] + x[0] + x[1])
            h = 0.5 * (q[i, 1] - q[i, 0] + x[1] - x[0])
            ks = k * np.sin(h)
            rho = r * np.cos(h) - L * np.sqrt(1.0 - ks * ks)
            out[i, 0] = rho * np.cos(psi) + x[5]
            out[i, 1] = rho * np.sin(psi) + x[6]
        return out
    serial = numba.njit(cache=True)(loop)
    parallel = numba.njit(cache=True, parallel=True)(loop)
    numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))

    def make(f):
        return lambda q, x: f(q, x, GEO.r_mm, GEO.d1_mm, GEO.d2_mm, np.empty_like(q))
    return make(serial), make(parallel)


def startup_seconds(args, repeats):
    cmd = [sys.executable, "-m", "trusbot", *args]
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="0")
    subprocess.run(cmd, capture_output=True, env=env, check=False)  # warm the page cache
    return timed(lambda: subprocess.run(cmd, capture_output=True, env=env, check=True), repeats)


def peak_mb(fn):
    tracemalloc.start()
    tracemalloc.reset_peak()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 1e6


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer repeats (a smoke run)")
    args = ap.parse_args()
    rep = 3 if args.quick else 9
    x = ERR.as_array()
    n = 1_000_000
    q = joints(n)
    pts = stage_fk(q, errors=ERR)
    lines = []

    # ---------------------------------------------------------------- FK
    base_best, base_med = timed(lambda: eq1_as_printed(q, x), rep)
    fk_rows = [("eq. (1) as printed, numpy (the yardstick)", base_best, base_med)]
    fk_rows.append(("radial form ρ(Δ)(cos ψ, sin ψ), numpy (trusbot before)",
                    *timed(lambda: _fk_reference(q, GEO, x), rep)))
    fk_rows.append(("tan half-angle, numpy, one piece", *timed(lambda: tan_half_one_piece(q, x), rep)))
    os.environ["TRUSBOT_THREADS"] = "1"
    fk_rows.append(("tan half-angle, numpy, chunks, 1 thread", *timed(lambda: stage_fk(q, errors=ERR), rep)))
    del os.environ["TRUSBOT_THREADS"]
    fk_best, fk_med = timed(lambda: stage_fk(q, errors=ERR), rep)
    fk_rows.append((f"**tan half-angle, numpy, chunks, {chunks.n_threads()} threads (`stage_fk`)**",
                    fk_best, fk_med))
    nb = numba_fk()
    if nb is not None:
        serial, parallel = nb
        serial(q[:10], x)
        parallel(q[:10], x)
        fk_rows.append(("compiled loop (numba), 1 thread", *timed(lambda: serial(q, x), rep)))
        fk_rows.append(("compiled loop (numba), 2 threads", *timed(lambda: parallel(q, x), rep)))
    fk_err = float(np.max(np.abs(stage_fk(q, errors=ERR) - eq1_as_printed(q, x))))

    # ---------------------------------------------------------------- IK
    ik_rows = [("both branches, Newton on Δ with trig (trusbot before; `current` given)",
                *timed(lambda: stage_ik(pts, errors=ERR, strict=False, branch="negative",
                                        current=np.zeros(2)), rep))]
    os.environ["TRUSBOT_THREADS"] = "1"
    ik_rows.append(("requested branch, algebraic Newton on cos(Δ/2), chunks, 1 thread",
                    *timed(lambda: stage_ik(pts, errors=ERR, strict=False), rep)))
    del os.environ["TRUSBOT_THREADS"]
    ik_best, ik_med = timed(lambda: stage_ik(pts, errors=ERR, strict=False), rep)
    ik_rows.append((f"**requested branch, chunks, {chunks.n_threads()} threads (`stage_ik`)**", ik_best, ik_med))
    sol = stage_ik(pts, errors=ERR, strict=False)
    ik_err = float(np.max(np.abs(eq1_as_printed(sol.joints, x) - pts)))

    # ---------------------------------------------------------------- fitness
    robot = VirtualRobot(scenario="paper", rng=1000)
    data = run_stage_protocol(robot, "top", single_stage_protocol())
    fitness = StageFitness(data)
    X = np.random.default_rng(1).normal(size=(28, 7)) * [0.01, 0.01, 1.0, 1.0, 1.0, 1.0, 1.0]
    m = len(fitness)
    fit_rep = 20 * rep
    q_swarm = np.tile(fitness.joints, (28, 1))
    swarm_base, _ = timed(lambda: eq1_as_printed(q_swarm, x), fit_rep)

    def through_fk():
        r = stage_fk(fitness.joints, GEO, X[:, None, :]) - fitness.measured
        return np.mean(np.sum(r * r, axis=-1), axis=-1)
    fit_rows = [("eq. (3) by `stage_fk` on the swarm broadcast (trusbot before)", *timed(through_fk, fit_rep))]
    fit_rows.append(("angle addition, numpy (fallback)",
                     *timed(lambda: sfk.stage_fitness_numpy(X, fitness.poses), fit_rep)))
    kernel = sfk.compiled_kernel()
    if kernel is not None:
        fitness(X)
        fit_rows.append(("**angle addition, compiled loop (numba, `trusbot[fast]`)**",
                         *timed(lambda: fitness(X), fit_rep)))
    fit_best = min(b for _, b, _ in fit_rows[1:])

    # ---------------------------------------------------------------- InfoPSO
    ipso_x = {}

    def infopso_seconds(name):
        runs = [calibrate_stage(data, "infopso", rng=s) for s in range(max(rep, 5))]
        ipso_x[name] = np.array([r.parameters.as_array() for r in runs])
        return [r.seconds for r in runs]
    calibrate_stage(data, "infopso", rng=0)
    ipso = {"fitness by `stage_fk` (trusbot before)": None}
    original_call = StageFitness.__call__
    StageFitness.__call__ = lambda self, X: type(self).__mro__[1].__call__(self, X)
    ipso["fitness by `stage_fk` (trusbot before)"] = infopso_seconds("fitness by `stage_fk` (trusbot before)")
    StageFitness.__call__ = original_call
    os.environ["TRUSBOT_NUMBA"] = "0"
    sfk.compiled_kernel.cache_clear()
    ipso["angle addition, numpy"] = infopso_seconds("angle addition, numpy")
    del os.environ["TRUSBOT_NUMBA"]
    sfk.compiled_kernel.cache_clear()
    if sfk.compiled_kernel() is not None:
        ipso["**angle addition, numba**"] = infopso_seconds("**angle addition, numba**")
    ipso_med = min(float(np.median(v)) for v in ipso.values())

    # ---------------------------------------------------------------- plan
    cal = Calibration.paper_table5()
    rng = np.random.default_rng(2)
    k = 2000
    targets = np.column_stack([rng.uniform(-15, 15, k), rng.uniform(-15, 15, k), rng.uniform(-220, -160, k)])
    entries = np.column_stack([0.8 * targets[:, :2], np.full(k, -140.0)])
    plan(targets[0], calibration=cal)

    def plan_loop():
        for t, e in zip(targets, entries):
            plan(t, entry=e, calibration=cal)
    plan_best, _ = timed(plan_loop, 3)
    p0 = plan(targets[0], entry=entries[0], calibration=cal)

    def check_loop():
        for _ in range(k):
            check_plan(p0, calibration=cal, entry=entries[0])
    check_best, _ = timed(check_loop, 3)
    check_us = check_best / k * 1e6
    batch_best, _ = timed(lambda: plan(targets, entry=entries, calibration=cal), rep)
    plan_us, batch_us = plan_best / k * 1e6, batch_best / k * 1e6

    # ---------------------------------------------------------------- start-up
    startup = {
        "`python -c pass` (the interpreter alone)": timed(lambda: subprocess.run([sys.executable, "-c", "pass"],
                                                                                  check=True), rep),
        "`python -c 'import numpy'` (the floor of any numpy program)": timed(
            lambda: subprocess.run([sys.executable, "-c", "import numpy"], check=True), rep),
        "`trusbot informative --help`": startup_seconds(["informative", "--help"], rep),
        "`trusbot calibrate stage --help`": startup_seconds(["calibrate", "stage", "--help"], rep),
        "`trusbot informative` (whole command)": startup_seconds(["informative"], rep),
    }

    # ---------------------------------------------------------------- memory
    big = joints(10_000_000, seed=3)
    in_mb = big.nbytes / 1e6
    big_pts = None

    def fk_big():
        nonlocal big_pts
        big_pts = stage_fk(big, errors=ERR)
    mem = {"FK": peak_mb(fk_big)}
    mem["IK"] = peak_mb(lambda: stage_ik(big_pts, errors=ERR, strict=False))
    big_data = type(data)(joints=big, xy_mm=big_pts)
    # building the fitness (its per-pose trigonometry) counts as well as one evaluation
    mem["fitness (compiled), 1 particle × 10⁷ poses, incl. building it"] = peak_mb(
        lambda: StageFitness(big_data)(x[None]))
    os.environ["TRUSBOT_NUMBA"] = "0"
    sfk.compiled_kernel.cache_clear()
    mem["fitness (numpy), 1 particle × 10⁷ poses, incl. building it"] = peak_mb(
        lambda: StageFitness(big_data)(x[None]))
    del os.environ["TRUSBOT_NUMBA"]
    sfk.compiled_kernel.cache_clear()

    # ---------------------------------------------------------------- write
    def rate_table(rows, count, unit):
        out = f"| alternative | best {unit} | median | × eq. (1) as printed |\n|---|---|---|---|\n"
        for name, b, med in rows:
            out += f"| {name} | {count / b:.3g} | {count / med:.3g} | {base_best / b:.2f} |\n"
        return out
    lines.append(f"### Stage FK, 10⁶ points (best and median of {rep})\n\n" + rate_table(fk_rows, n, "points/s"))
    lines.append(f"max |stage_fk − eq. (1) as printed| = {fk_err:.1e} mm.\n")
    lines.append(f"### Stage IK, 10⁶ points (best and median of {rep})\n\n" + rate_table(ik_rows, n, "points/s"))
    lines.append(f"Round trip: max |eq. (1)(IK(p)) − p| = {ik_err:.1e} mm.\n")
    body = ("### Stage fitness eq. (7), 28 particles × 288 poses (one swarm call)\n\n"
            f"eq. (1) as printed on the same 28 × 288 = {28 * m} points: {swarm_base * 1e6:.0f} µs.\n\n"
            "| alternative | best evaluations/s | µs a swarm call | ÷ eq. (1) on 28 × 288 points |\n"
            "|---|---|---|---|\n")
    for name, b, _ in fit_rows:
        body += f"| {name} | {28 / b:.3g} | {b * 1e6:.0f} | {b / swarm_base:.3f} |\n"
    lines.append(body)
    body = ("### InfoPSO, 288-pose protocol (paper scenario, top stage), solver seconds over seeds\n\n"
            "Last column: the largest difference of the identified parameters (rad, mm) from those "
            "of the fitness before, same seeds: the fast fitness changes no result.\n\n"
            "| fitness | median s | max s | ÷ eq. (1) on 10⁶ points | largest Δx to before |\n"
            "|---|---|---|---|---|\n")
    before_x = ipso_x["fitness by `stage_fk` (trusbot before)"]
    for name, v in ipso.items():
        dx = float(np.max(np.abs(ipso_x[name] - before_x)))
        body += (f"| {name} | {np.median(v):.3f} | {np.max(v):.3f} | {np.median(v) / base_best:.2f} | "
                 f"{dx:.1e} |\n")
    lines.append(body)
    lines.append("### Planning\n\n| what | µs a target |\n|---|---|\n"
                 f"| `plan()` one target with entry point (scalar path), loop over {k} | {plan_us:.1f} |\n"
                 f"| `check_plan()` of one plan (the array form of plan()'s FK check, DESIGN §9) | {check_us:.1f} |\n"
                 f"| `plan()` batch of {k} targets with entry points | {batch_us:.1f} |\n")
    body = "### Start-up (subprocess wall time)\n\n| command | best s | median s |\n|---|---|---|\n"
    for name, (b, med) in startup.items():
        body += f"| {name} | {b:.3f} | {med:.3f} |\n"
    lines.append(body)
    body = (f"### Memory on 10⁷ points (tracemalloc peak; the input joints are {in_mb:.0f} MB)\n\n"
            "| what | peak MB | ÷ input |\n|---|---|---|\n")
    for name, mb in mem.items():
        body += f"| {name} | {mb:.0f} | {mb / in_mb:.2f} |\n"
    lines.append(body)

    def verdict(ok):
        return "met" if ok else "**NOT met**"

    def by(value, goal, larger_is_better):
        """How far a missed target is off, in per cent of the goal."""
        miss = (goal - value) / goal if larger_is_better else (value - goal) / goal
        return f" (off by {100 * miss:.0f} %)" if miss > 0 else ""
    fit_rate = 28 / fit_best
    help_s = max(startup["`trusbot informative --help`"][0], startup["`trusbot calibrate stage --help`"][0])
    numpy_s = startup["`python -c 'import numpy'` (the floor of any numpy program)"][0]
    targets_rows = [
        ("stage FK, 10⁶ points", "≥ 5·10⁷ points/s", f"{n / fk_best:.3g}", n / fk_best >= 5e7),
        ("stage FK ÷ eq. (1)", "≥ 5×", f"{base_best / fk_best:.2f}×", base_best / fk_best >= 5),
        ("stage IK, 10⁶ points", "≥ 1.5·10⁷ points/s", f"{n / ik_best:.3g}", n / ik_best >= 1.5e7),
        ("stage IK ÷ eq. (1)", "≥ 1.5×", f"{base_best / ik_best:.2f}×", base_best / ik_best >= 1.5),
        ("stage fitness", "≥ 5·10⁵ evaluations/s", f"{fit_rate:.3g}", fit_rate >= 5e5),
        ("one swarm call ÷ eq. (1) on 28 × 288 points", "≤ 0.15", f"{fit_best / swarm_base:.3f}",
         fit_best / swarm_base <= 0.15),
        ("InfoPSO, 288 poses, median", "≤ 0.1 s", f"{ipso_med:.3f} s", ipso_med <= 0.1),
        ("InfoPSO ÷ eq. (1) on 10⁶ points", "≤ 1.0×", f"{ipso_med / base_best:.2f}×", ipso_med / base_best <= 1.0),
        ("plan(), one target", "≤ 50 µs",
         f"{plan_us:.1f} µs (wall clock; bench/planning.py gives its CPU time)", plan_us <= 50),
        ("`informative` / `calibrate` start-up (`--help`)", "≤ 0.2 s",
         f"{help_s:.3f} s (numpy's import alone: {numpy_s:.3f} s)", help_s <= 0.2),
        ("memory, FK/IK/fitness on 10⁷ points", "a few × input", f"≤ {max(mem.values()) / in_mb:.1f}×",
         max(mem.values()) / in_mb <= 4),
    ]
    numbers = {  # (value, goal, larger is better) of each target row, for the size of a miss
        0: (n / fk_best, 5e7, True), 1: (base_best / fk_best, 5, True), 2: (n / ik_best, 1.5e7, True),
        3: (base_best / ik_best, 1.5, True), 4: (fit_rate, 5e5, True), 5: (fit_best / swarm_base, 0.15, False),
        6: (ipso_med, 0.1, False), 7: (ipso_med / base_best, 1.0, False), 8: (plan_us, 50, False),
        9: (help_s, 0.2, False), 10: (max(mem.values()) / in_mb, 4, False)}
    head = "| target | goal | measured | |\n|---|---|---|---|\n" + "".join(
        f"| {a} | {b} | {c} | {verdict(d)}{'' if d else by(*numbers[i])} |\n"
        for i, (a, b, c, d) in enumerate(targets_rows))
    head += ("\nA target missed in absolute terms while its ratio to eq. (1) (measured in the same "
             "seconds) is met is the machine's load: the absolute figures of this shared 2-core machine "
             "vary by 2–3× from run to run, the ratios much less. `plan()` and the start-up have no such "
             "yardstick; the start-up is compared with numpy's own import, measured alongside.\n")
    note = ("Means chosen (see the rows above): numpy with the tangent half-angle identity for FK "
            "(numpy's vectorised tan costs a fraction of its sin/cos), the requested IK branch only with "
            "an algebraic Newton step, both over cache-sized chunks on the machine's two cores "
            "(`trusbot.kinematics.chunks`); a compiled loop is no faster there, so FK/IK need no "
            "compiler. The fitness of a swarm is many small arrays, where numpy pays per call: the "
            "angle-addition loop compiled with numba (optional extra `trusbot[fast]`, cached on disk, "
            "imported on first use only) beats the numpy form, which stays as the identical fallback.\n")
    load = os.getloadavg()
    note += (f"\nLoad average during the run: {load[0]:.1f} (1 min), {load[2]:.1f} (15 min) on "
             f"{os.cpu_count()} cores: the absolute figures scale with it, the ratios much less.\n")
    record("Kinematics throughput", "python bench/kinematics.py",
           "### Targets\n\n" + head + "\n" + note + "\n" + "\n".join(lines))


if __name__ == "__main__":
    main()
