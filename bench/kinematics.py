"""Kinematics throughput: batched stage FK and IK on 10⁶ points, single-call plan latency.

Run: ``python bench/kinematics.py`` (or ``make bench``). Targets (issue 2):
FK ≥ 10⁷ points/s, IK ≥ 10⁶ points/s, plan ≤ 1 ms per call.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _record import record  # noqa: E402

from trusbot import Calibration  # noqa: E402
from trusbot.kinematics import stage_fk, stage_ik  # noqa: E402
from trusbot.planning import plan  # noqa: E402


def best_of(fn, repeats=5):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), float(np.median(times))


def main() -> None:
    n = 1_000_000
    rng = np.random.default_rng(0)
    th1 = rng.uniform(-np.pi, np.pi, n)
    q = np.stack([th1, th1 + rng.uniform(np.radians(30), np.radians(50), n)], axis=-1)
    errors = Calibration.paper_table5().top
    pts = stage_fk(q, errors=errors)
    fk_best, fk_med = best_of(lambda: stage_fk(q, errors=errors))
    ik_best, ik_med = best_of(lambda: stage_ik(pts, errors=errors, strict=False))
    sol = stage_ik(pts, errors=errors, strict=False)
    err = np.abs(stage_fk(sol.joints, errors=errors) - pts).max()

    cal = Calibration.paper_table5()
    targets = np.column_stack([rng.uniform(-15, 15, 2000), rng.uniform(-15, 15, 2000),
                               rng.uniform(-220, -160, 2000)])
    plan(targets[0], calibration=cal)
    t0 = time.perf_counter()
    for t in targets:
        plan(t, entry=[0.8 * t[0], 0.8 * t[1], -140.0], calibration=cal)
    plan_ms = (time.perf_counter() - t0) / len(targets) * 1e3

    rows = [
        ("stage FK (eq. 3), 10⁶ points", f"{n / fk_best:.3g} points/s", f"{n / fk_med:.3g}", "≥ 1e7", n / fk_best >= 1e7),
        ("stage IK (closed form), 10⁶ points", f"{n / ik_best:.3g} points/s", f"{n / ik_med:.3g}", "≥ 1e6", n / ik_best >= 1e6),
        ("plan(), one target with entry point", f"{plan_ms:.3f} ms/call", "", "≤ 1 ms", plan_ms <= 1.0),
    ]
    body = "| what | best of 5 | median | target | met |\n|---|---|---|---|---|\n"
    body += "\n".join(f"| {a} | {b} | {c} | {d} | {'yes' if e else 'NO'} |" for a, b, c, d, e in rows)
    body += f"\n\nIK round trip on the 10⁶ points: max |FK(IK(p)) − p| = {err:.2e} mm.\n"
    record("Kinematics throughput", "python bench/kinematics.py", body)


if __name__ == "__main__":
    main()
