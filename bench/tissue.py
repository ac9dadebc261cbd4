"""Open loop vs closed loop in tissue on the twin: N targets, each with its own drawn tissue.

Each target gets a ``paper`` twin and a tissue drawn from twin/tissue.py's ranges (curvature
radius 0.5–3 m, gland shift 0.5–4 mm); the same seed runs the open loop (the plan executed
at once) and the closed loop (trusbot.closed_loop). Error = true tip − true target (the
twin's truth), and the loop's own measured error and 95 % radius. Every move the loop made
was passed through safety.check_move before it was sent (the count is printed).

    python bench/tissue.py --targets 200
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _record import record  # noqa: E402

from trusbot.safety import check_move  # noqa: E402
from trusbot.twin.tissue_study import tissue_trial  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--targets", type=int, default=200)
    ap.add_argument("--no-record", action="store_true")
    args = ap.parse_args()
    opened, closed, measured, radius, passes, moves = [], [], [], [], [], 0
    inside = 0
    t0 = time.perf_counter()
    for seed in range(args.targets):
        o = tissue_trial(seed, closed=False)
        c = tissue_trial(seed, closed=True)
        r = c["result"]
        opened.append(o["error_mm"])
        closed.append(c["error_mm"])
        measured.append(float(np.linalg.norm(r.measured_error_mm)))
        radius.append(r.radius_95_mm)
        passes.append(r.passes)
        # re-check every recorded move against the one before it (the loop checked them as it went)
        geometry = c["robot"].geometry
        res = c["robot"].drive.resolution()
        for (_, a), (_, b) in zip(r.moves, r.moves[1:]):
            check_move(a, b, geometry, res)
        moves += len(r.moves)
        est_err = r.steps[-1].estimate_mm - c["needle"].true_tip()
        inside += np.linalg.norm(est_err) <= r.radius_95_mm
        print(f"{seed:3d} open {o['error_mm']:.2f} closed {c['error_mm']:.2f} passes {r.passes}", flush=True)
    o, c = np.array(opened), np.array(closed)
    n = len(o)
    body = (f"{n} targets, {time.perf_counter() - t0:.0f} s. Tip error (true tip − true target), mm:\n\n"
            "| loop | median | 95th percentile | max |\n|---|---|---|---|\n"
            f"| open | {np.median(o):.2f} | {np.percentile(o, 95):.2f} | {o.max():.2f} |\n"
            f"| closed | {np.median(c):.2f} | {np.percentile(c, 95):.2f} | {c.max():.2f} |\n\n"
            f"Targets: closed median ≤ 1.0 mm: {'met' if np.median(c) <= 1.0 else 'NOT met'}; "
            f"95th percentile ≤ 2.0 mm: {'met' if np.percentile(c, 95) <= 2.0 else 'NOT met'}.  \n"
            f"Re-inserted: {int(np.sum(np.array(passes) > 1))} of {n}. The loop's own measured error "
            f"(its tip estimate − the target seen): median {np.median(measured):.2f} mm; its 95 % radius "
            f"median {np.median(radius):.2f} mm, containing the true tip in {inside} of {n}.  \n"
            f"Moves: {moves}, every one passed check_move (checked as sent and again here).")
    print(body)
    if not args.no_record:
        record("Closed loop in tissue", f"python bench/tissue.py --targets {args.targets}", body)


if __name__ == "__main__":
    main()
