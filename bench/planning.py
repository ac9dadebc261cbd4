"""Planner speed: plan() of one target and of a batch of 10⁴ (per target), each as a ratio to eq. (1).

The yardstick is the paper's eq. (1) as printed in plain numpy (``bench/kinematics.py``),
measured in the same run on as many points: one point for one plan(), 10⁴ for a batch
of 10⁴ targets. Each figure is the best of several repeats, by the wall clock and by the
CPU time of this (single-threaded) process: on a shared machine the wall clock counts the
other processes' turns too, the CPU time is this process's own cost. The one-target time
is set beside its two biggest parts, one stage IK and the probe joints, timed alone.
Targets (issue 22 item 3): plan() one target ≤ 50 µs, ≤ 2 µs a target in a batch of 10⁴.

Run: ``python bench/planning.py [--quick]``; writes the "Planner speed" section of RESULTS.md.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from _record import record
from kinematics import ERR, eq1_as_printed, joints

from trusbot.kinematics.probe import probe_joints
from trusbot.kinematics.stage_ik import stage_ik
from trusbot.params import Calibration, RobotGeometry
from trusbot.planning import plan


def per_call_us(fn, calls: int, repeats: int) -> tuple[float, float]:
    """(wall, CPU) µs per call of ``fn()``: the best over ``repeats`` loops of ``calls`` calls."""
    wall, cpu = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        for _ in range(calls):
            fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return min(wall) / calls * 1e6, min(cpu) / calls * 1e6


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer repeats (a smoke run)")
    args = ap.parse_args()
    rep, calls, n = (3, 300, 10_000) if args.quick else (7, 2000, 10_000)
    load = os.getloadavg()[0]
    geometry, x = RobotGeometry(), ERR.as_array()
    rng = np.random.default_rng(2)
    targets = np.column_stack([rng.uniform(-15, 15, n), rng.uniform(-15, 15, n), rng.uniform(-220, -160, n)])
    entries = np.column_stack([0.8 * targets[:, :2], np.full(n, -140.0)])
    one_q, many_q = joints(1), joints(n)
    eq1_one = per_call_us(lambda: eq1_as_printed(one_q, x), calls, rep)
    eq1_many = per_call_us(lambda: eq1_as_printed(many_q, x), 1, rep)

    def measure(label: str, cal: Calibration) -> tuple:
        t, e = targets[0], entries[0]
        p = plan(t, entry=e, calibration=cal)
        whole = per_call_us(lambda: plan(t, entry=e, calibration=cal), calls, rep)
        top = p.t1_mm[:2] - [cal.assembly.dx_t, cal.assembly.dy_t]
        ik = per_call_us(lambda: stage_ik(top, geometry.top, cal.top, strict=False), calls, rep)
        probe = per_call_us(lambda: probe_joints(t, geometry.probe, cal.probe, strict=False), calls, rep)
        batch = plan(targets, entry=entries, calibration=cal)
        many = per_call_us(lambda: plan(targets, entry=entries, calibration=cal), 1, max(3, rep // 2))
        return (label, whole, ik, probe, tuple(v / n for v in many), float(np.mean(batch.reachable)))

    rows = [measure("design model", Calibration()), measure("paper Table 5 calibration", Calibration.paper_table5())]
    # a batch where many targets are refused: each refusal carries its message with the numbers
    wide = np.column_stack([rng.uniform(-45, 45, n), rng.uniform(-45, 45, n), rng.uniform(-320, -60, n)])
    wide_entries = np.column_stack([rng.uniform(0.3, 1.0, n)[:, None] * wide[:, :2], rng.uniform(-160, -100, n)])
    cal5 = Calibration.paper_table5()
    wide_plan = plan(wide, entry=wide_entries, calibration=cal5)
    wide_time = per_call_us(lambda: plan(wide, entry=wide_entries, calibration=cal5), 1, max(3, rep // 2))
    refused = 1.0 - float(np.mean(wide_plan.reachable))

    body = (f"Load average at the start: {load:.1f} on {os.cpu_count()} cores. Each cell is wall clock / "
            "CPU time of this process (best of the repeats); the targets are judged by the CPU time, the "
            "process's own cost (the wall clock adds the other processes' turns).\n\n"
            "Plans with an entry point (targets x, y ∈ [−15, 15] mm, z ∈ [−220, −160] mm). "
            f"Yardstick in the same run: eq. (1) as printed, numpy: {eq1_one[0]:.1f} / {eq1_one[1]:.1f} µs for "
            f"one point, {eq1_many[0]:.0f} / {eq1_many[1]:.0f} µs for {n} points "
            f"({eq1_many[1] / n * 1e3:.1f} ns a point by CPU).\n\n"
            "| model | plan() one target µs | × eq. (1) one point (CPU) | one stage IK µs | probe joints µs | "
            "plan() of 10⁴: µs a target | × eq. (1) a point (CPU) | planned |\n"
            "|---|---|---|---|---|---|---|---|\n")
    for label, whole, ik, probe, batch, reachable in rows:
        body += (f"| {label} | {whole[0]:.1f} / {whole[1]:.1f} | {whole[1] / eq1_one[1]:.1f} | "
                 f"{ik[0]:.1f} / {ik[1]:.1f} (×2) | {probe[0]:.1f} / {probe[1]:.1f} | "
                 f"{batch[0]:.2f} / {batch[1]:.2f} | {batch[1] / (eq1_many[1] / n):.0f} | {reachable:.1%} |\n")
    body += (f"\nA batch of {n} wider targets (x, y ∈ [−45, 45] mm, z ∈ [−320, −60] mm, entries 0.3–1.0 × "
             f"their x, y at z ∈ [−160, −100] mm), Table 5 calibration: {refused:.1%} refused, each with its "
             f"reason; {wide_time[0] / n:.2f} / {wide_time[1] / n:.2f} µs a target (the message of a refusal "
             "is made for its row alone).\n")
    worst_one, worst_batch = max(r[1][1] for r in rows), max(r[4][1] for r in rows)
    body += (f"\nTargets, by CPU time: plan() one target ≤ 50 µs: {worst_one:.1f} µs, "
             f"{'met' if worst_one <= 50 else '**NOT met**'}; ≤ 2 µs a target in a batch of 10⁴: "
             f"{worst_batch:.2f} µs, {'met' if worst_batch <= 2 else '**NOT met**'}. By the wall clock: "
             f"{max(r[1][0] for r in rows):.1f} µs and {max(r[4][0] for r in rows):.2f} µs. One target and "
             "a batch run the same checks (one implementation, on floats or on arrays) and agree bit for bit; "
             "the forward-kinematics check is part of both figures.\n")
    record("Planner speed", "python bench/planning.py" + (" --quick" if args.quick else ""), body)


if __name__ == "__main__":
    main()
