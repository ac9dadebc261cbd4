"""Open loop vs closed loop in tissue on the twin: N targets, each with its own drawn tissue.

Each target gets a ``paper`` twin and a tissue drawn from twin/tissue.py's ranges (curvature
radius 0.5–3 m, gland shift 0.5–4 mm); the same seed runs the open loop (the plan executed
at once) and the closed loop (trusbot.closed_loop, frames of 512 × 512 pixels of 0.2 mm).
Error = true tip − true target (the twin's truth), and the loop's own measured error and
95 % radius, and whether its estimate holds the truth (the sphere of its 95 % radius, its 95 %
ellipsoid; its κ interval), the detections that failed and why each re-insertion was made.
Every move the loop made was passed through safety.check_move before it was sent, and the
recorded sequence is checked again here.

    python bench/tissue.py --targets 200
    # or in parts (one line per target appended to a file), then the summary:
    python bench/tissue.py --first 0 --count 100 --rows part.jsonl
    python bench/tissue.py --first 100 --count 100 --rows part.jsonl
    python bench/tissue.py --summarise part.jsonl [--load-log LOAD.txt]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _record import record  # noqa: E402

from trusbot.safety import check_move  # noqa: E402
from trusbot.twin.tissue_study import tissue_trial  # noqa: E402


def run_target(seed: int) -> dict:
    o = tissue_trial(seed, closed=False)
    c = tissue_trial(seed, closed=True)
    r = c["result"]
    geometry = c["robot"].geometry
    res = c["robot"].drive.resolution()
    for (_, a), (_, b) in zip(r.moves, r.moves[1:]):
        check_move(a, b, geometry, res)
    est_err = r.steps[-1].estimate_mm - c["needle"].true_tip()
    # the measured error (filtered tip − filtered target) against the truth, in its own covariance
    err_err = r.measured_error_mm - c["error_vec_mm"]
    return {"seed": seed, "open_mm": o["error_mm"], "closed_mm": c["error_mm"],
            "closed_vec_mm": np.asarray(c["error_vec_mm"]).round(4).tolist(),
            "measured_mm": float(np.linalg.norm(r.measured_error_mm)), "radius_95_mm": r.radius_95_mm,
            "inside_95": bool(np.linalg.norm(est_err) <= r.radius_95_mm),
            "tip_m2": float(est_err @ np.linalg.solve(r.tip_covariance_mm2, est_err)),
            "tip_error_vec_mm": est_err.round(4).tolist(),
            "tip_sd_mm": np.sqrt(np.diag(r.tip_covariance_mm2)).round(4).tolist(),
            "error_m2": float(err_err @ np.linalg.solve(r.measured_covariance_mm2, err_err)),
            "passes": r.passes, "moves": len(r.moves), "radius_of_curvature_m": 1e-3 / c["tissue"].curvature_per_mm,
            "curvature_per_mm": c["tissue"].curvature_per_mm, "curvature_est_per_mm": r.curvature_per_mm,
            "curvature_sd_per_mm": r.curvature_sd_per_mm, "gland_shift_mm": c["tissue"].gland_shift_mm,
            "sagittal_missed": r.sagittal_missed, "transverse_missed": r.transverse_missed, "rejected": r.rejected,
            "sagittal_frames": len(r.steps), "reinsertions": r.reinsertions}


def load_words(path: str | None) -> str:
    """The machine's 1-minute load average over the run, from a file of "epoch load" lines (or "")."""
    if not path:
        return ""
    loads = np.array([float(line.split()[1]) for line in Path(path).read_text().splitlines() if line.strip()])
    return (f"Load (1-minute average, sampled every 30 s over the run, {len(loads)} samples): median "
            f"{np.median(loads):.1f}, {loads.min():.1f}–{loads.max():.1f} on {os.cpu_count()} cores.  \n")


def summarise(rows: list[dict], seconds: float | None, command: str, write: bool, load: str = "") -> None:
    o = np.array([x["open_mm"] for x in rows])
    c = np.array([x["closed_mm"] for x in rows])
    n = len(rows)
    took = "" if seconds is None else f", {seconds:.0f} s"
    passes = np.bincount([x["passes"] for x in rows], minlength=4)
    tail = sorted((x for x in rows if x["closed_mm"] > 2.0), key=lambda x: -x["closed_mm"])
    frames = sum(x["sagittal_frames"] for x in rows)
    k_in = sum(abs(x["curvature_est_per_mm"] - x["curvature_per_mm"]) <= 1.96 * x["curvature_sd_per_mm"] for x in rows)
    why = {"predicted": 0, "arrived": 0, "sagittal": 0}
    for x in rows:
        for text in x["reinsertions"]:
            why["predicted" if "predicted" in text else "arrived" if "arrived" in text else "sagittal"] += 1
    body = (load + f"{n} targets (seeds {min(x['seed'] for x in rows)}–{max(x['seed'] for x in rows)}){took}. "
            "Tip error (true tip − true target), mm:\n\n"
            "| loop | median | 95th percentile | max |\n|---|---|---|---|\n"
            f"| open | {np.median(o):.2f} | {np.percentile(o, 95):.2f} | {o.max():.2f} |\n"
            f"| closed | {np.median(c):.2f} | {np.percentile(c, 95):.2f} | {c.max():.2f} |\n\n"
            f"Targets: closed median ≤ 1.0 mm: {'met' if np.median(c) <= 1.0 else 'NOT met'}; "
            f"95th percentile ≤ 2.0 mm: {'met' if np.percentile(c, 95) <= 2.0 else 'NOT met'}. "
            f"Beyond 2 mm: {len(tail)} of {n}"
            + (" (" + ", ".join(f"seed {x['seed']} {x['closed_mm']:.2f} mm after {x['passes']}" for x in tail[:8])
               + ")" if tail else "") + ".  \n"
            f"Insertions per target: one {passes[1]}, two {passes[2]}, three {passes[3]}; re-insertions "
            f"{sum(why.values())}: {why['predicted']} on a predicted final miss beyond the goal, {why['arrived']} on "
            f"arrival, {why['sagittal']} because the sagittal plane never saw the needle (out of the "
            "beam).  \n"
            f"The filter: its 95 % radius (the sphere holding 95 % of its tip estimate) contains the true tip in "
            f"{sum(x['inside_95'] for x in rows)} of {n}, its 95 % ellipsoid in "
            f"{sum(x['tip_m2'] <= 7.815 for x in rows)}; "
            f"the measured error (its tip − its target) lies within the 95 % ellipsoid of its covariance of the true "
            f"error in {sum(x['error_m2'] <= 7.815 for x in rows)}; radius median "
            f"{np.median([x['radius_95_mm'] for x in rows]):.2f} mm. Its κ's 95 % interval holds the tissue's in "
            f"{k_in} of {n}.  \n"
            f"Detections that failed (said, counted, not used): sagittal frames with no needle found "
            f"{sum(x['sagittal_missed'] for x in rows)} of {frames}, transverse crossings not found "
            f"{sum(x['transverse_missed'] for x in rows)}, detections beyond the 99.9 % gate "
            f"{sum(x['rejected'] for x in rows)}.  \n"
            f"Moves: {sum(x['moves'] for x in rows)}, every one passed check_move (checked as sent and again "
            "here).")
    print(body)
    if write:
        record("Closed loop in tissue", command, body)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--targets", type=int, default=200)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--count", type=int, default=None)
    ap.add_argument("--rows", metavar="FILE.jsonl", help="append one line per target; no summary")
    ap.add_argument("--summarise", metavar="FILE.jsonl", help="summarise (and record) the rows of a file")
    ap.add_argument("--no-record", action="store_true")
    ap.add_argument("--load-log", metavar="FILE", help="lines of 'epoch load' sampled during the run, for the summary")
    args = ap.parse_args()
    if args.summarise:
        rows = [json.loads(line) for line in Path(args.summarise).read_text().splitlines() if line.strip()]
        rows = list({x["seed"]: x for x in rows}.values())
        summarise(rows, None, "python bench/tissue.py --first 0 --count 100 --rows ROWS & python bench/tissue.py "
                  "--first 100 --count 100 --rows ROWS; python bench/tissue.py --summarise ROWS",
                  not args.no_record, load_words(args.load_log))
        return
    count = args.targets if args.count is None else args.count
    t0 = time.perf_counter()
    rows = []
    for seed in range(args.first, args.first + count):
        row = run_target(seed)
        rows.append(row)
        print(f"{seed:3d} open {row['open_mm']:.2f} closed {row['closed_mm']:.2f} passes {row['passes']}",
              flush=True)
        if args.rows:
            with open(args.rows, "a") as f:
                f.write(json.dumps(row) + "\n")
    if not args.rows:
        summarise(rows, time.perf_counter() - t0, f"python bench/tissue.py --targets {count}", not args.no_record)


if __name__ == "__main__":
    main()
