"""Planner speed: plan() one target and plan_many() per target, each as a ratio to eq. (1).

The yardstick is the paper's eq. (1) as printed in plain numpy (``bench/kinematics.py``),
measured in the same run on as many points: one point for one plan(), 10⁴ for a batch
of 10⁴ targets. The one-target time is split into its parts (stage IK, probe joints,
the forward-kinematics check of DESIGN §9) by timing each part alone on the same target.
Targets (issue 22 item 3): plan() one target ≤ 50 µs, ≤ 2 µs a target in a batch of 10⁴.

Run: ``python bench/planning.py [--quick]``; writes the "Planner speed" section of RESULTS.md.
"""

from __future__ import annotations

import argparse

import numpy as np
from _record import record
from kinematics import ERR, eq1_as_printed, joints, timed

from trusbot.kinematics.compliance import compliance_of, deflected_stage_ik
from trusbot.kinematics.probe import probe_joints_for_target
from trusbot.params import Calibration, RobotGeometry
from trusbot.planning import check_plan, plan
from trusbot.planning_batch import plan_many


def per_call_us(fn, calls: int, repeats: int) -> float:
    """Best over ``repeats`` of the mean µs of ``fn()`` over ``calls`` calls."""
    def loop():
        for _ in range(calls):
            fn()
    return timed(loop, repeats)[0] / calls * 1e6


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer repeats (a smoke run)")
    args = ap.parse_args()
    rep, calls, n = (3, 300, 10_000) if args.quick else (7, 2000, 10_000)
    geometry, x = RobotGeometry(), ERR.as_array()
    rng = np.random.default_rng(2)
    targets = np.column_stack([rng.uniform(-15, 15, n), rng.uniform(-15, 15, n), rng.uniform(-220, -160, n)])
    entries = np.column_stack([0.8 * targets[:, :2], np.full(n, -140.0)])
    one_q, many_q = joints(1), joints(n)
    eq1_one = per_call_us(lambda: eq1_as_printed(one_q, x), calls, rep)
    eq1_many = timed(lambda: eq1_as_printed(many_q, x), rep)[0] * 1e6

    def measure(label: str, cal: Calibration) -> tuple:
        t, e = targets[0], entries[0]
        p = plan(t, entry=e, calibration=cal)
        whole = per_call_us(lambda: plan(t, entry=e, calibration=cal), calls, rep)
        check = per_call_us(lambda: check_plan(p, geometry, cal, entry=e), calls, rep)
        ik = per_call_us(lambda: deflected_stage_ik(p.t1_mm[:2] - [cal.assembly.dx_t, cal.assembly.dy_t],
                                                    geometry.top, cal.top, compliance_of(cal, "top")),
                         calls, rep)
        probe = per_call_us(lambda: probe_joints_for_target(t, geometry.probe, cal.probe), calls, rep)
        batch = timed(lambda: plan_many(targets, entries=entries, calibration=cal), max(3, rep // 2))[0] * 1e6
        return label, whole, check, ik, probe, batch / n

    rows = [measure("design model", Calibration()), measure("paper Table 5 calibration", Calibration.paper_table5())]

    body = ("Plans with an entry point (targets x, y ∈ [−15, 15] mm, z ∈ [−220, −160] mm). "
            f"Yardstick in the same run: eq. (1) as printed, numpy: {eq1_one:.1f} µs for one point, "
            f"{eq1_many:.0f} µs for {n} points ({eq1_many / n * 1e3:.1f} ns a point).\n\n"
            "| model | plan() one target µs | × eq. (1) one point | of which check_plan() | "
            "one stage IK | probe joints | rest | plan_many() µs a target (10⁴) | × eq. (1) a point |\n"
            "|---|---|---|---|---|---|---|---|---|\n")
    for label, whole, check, ik, probe, batch in rows:
        rest = whole - check - 2 * ik - probe
        body += (f"| {label} | {whole:.1f} | {whole / eq1_one:.1f} | {check:.1f} | {ik:.1f} (×2) | "
                 f"{probe:.1f} | {rest:.1f} | {batch:.2f} | {batch / (eq1_many / n):.0f} |\n")
    worst_one, worst_batch = max(r[1] for r in rows), max(r[5] for r in rows)
    body += (f"\nTargets: plan() one target ≤ 50 µs: {worst_one:.1f} µs, "
             f"{'met' if worst_one <= 50 else '**NOT met**'}; ≤ 2 µs a target in a batch of 10⁴: "
             f"{worst_batch:.2f} µs, {'met' if worst_batch <= 2 else '**NOT met**'}. "
             "The parts are timed alone; 'rest' is plan()'s own arithmetic (the needle line, the limit "
             "checks, the Plan) and the calls' overhead.\n")
    record("Planner speed", "python bench/planning.py" + (" --quick" if args.quick else ""), body)


if __name__ == "__main__":
    main()
