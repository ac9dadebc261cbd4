"""TRUS frames and needle detection: speed of the twin's simulator, and the detector on foreign frames.

1. The twin's B-mode simulator (trusbot.imaging.bmode): frames/s of 512 × 512 with a needle.
2. trusbot.imaging.detect_needle on frames from bench/needle_frames.py, a generator written
   for this benchmark (point scatterers, RF pulse + Hilbert envelope, log or power-law
   compression, a capsule, calcifications, bent needles; no code shared with the twin's).
   Thresholds were set on the twin's frames, on the benchmark's development seeds (7 and 8)
   and on a third generator of the tests (tests/imaging/_other_frames.py); the figures below
   are from another seed (``--seed``, default 2027), never looked at
   while tuning. Tip error = |detected − true| in mm; "found" counts a detection with the
   tip within 2 mm; a false detection is ``found`` on a needle-free frame. Also the z² of
   the tip errors under the detector's covariance (2 degrees of freedom: 95 % below 5.99).

    python bench/imaging.py --frames 300
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _record import record  # noqa: E402
from needle_frames import make_frame  # noqa: E402

from trusbot.imaging import NeedleEcho, detect_needle, simulate_bmode  # noqa: E402


def simulator_speed(n: int = 60) -> tuple[float, float]:
    """Frames/s of 512 × 512 with a needle: by wall clock and by this process's CPU time."""
    rng = np.random.default_rng(0)
    cols = np.arange(-20.0, 300.0, 0.5)
    echo = NeedleEcho(200 + 0.1 * cols, cols, np.zeros_like(cols))
    simulate_bmode((512, 512), 0.15, needle=echo, rng=rng)
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n):
        simulate_bmode((512, 512), 0.15, needle=echo, rng=rng)
    return n / (time.perf_counter() - t0), n / (time.process_time() - c0)


def clipped_fraction(frame: np.ndarray, truth: dict, n: int = 60) -> float:
    """Fraction of the true shaft along which the display is at its ceiling within 1 mm above and below it."""
    S = truth["pixel_mm"]
    entry, tip = np.array(truth["entry_mm"]) / S, np.array(truth["tip_mm"]) / S
    ceiling = np.percentile(frame[::4, ::4], 99.9) - 1
    half = max(int(1.0 / S), 1)
    pts = entry[None, :] + np.linspace(0.0, 1.0, n)[:, None] * (tip - entry)[None, :]
    return float(np.mean([np.all(frame[max(int(r) - half, 0): int(r) + half + 1, int(c)] >= ceiling) for c, r in pts]))


def miss_class(d, error: float, clipped: float) -> str:
    """Why a needle frame was missed: the display clipped around the shaft, a tip > 2 mm off, or the reason."""
    if clipped > 0.5:
        return "display clipped within 1 mm around the shaft over most of it"
    if d.found:
        return f"found with the tip {'beyond' if error > 2 else 'within'} 2 mm"
    for key, why in (("mm long", "the best line's run is under 5 mm"), ("scores", "its detection statistic is under 20"),
                     ("bends", "it bends more than steel (a capsule?)")):
        if key in d.reason:
            return "not found: " + why
    return "not found: " + d.reason.split(" (")[0]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--seed", type=int, default=2027)
    ap.add_argument("--no-record", action="store_true")
    args = ap.parse_args()
    fps, fps_cpu = simulator_speed()
    load = os.getloadavg()[0]
    rng = np.random.default_rng(args.seed)
    errors, z2, times, cpu, false, misses = [], [], [], [], 0, Counter()
    for _ in range(args.frames):
        frame, truth = make_frame(rng, needle=True, shape=(512, 512))
        t0, c0 = time.perf_counter(), time.process_time()
        d = detect_needle(frame, truth["pixel_mm"])
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        if d.found:
            e = d.tip_mm - np.array(truth["tip_mm"])
            errors.append(float(np.hypot(*e)))
            z2.append(float(e @ np.linalg.solve(d.covariance_mm2, e)))
        else:
            errors.append(np.inf)
        if errors[-1] > 2.0:
            misses[miss_class(d, errors[-1], clipped_fraction(frame, truth))] += 1
        free, truth0 = make_frame(rng, needle=False, shape=(512, 512))
        t0, c0 = time.perf_counter(), time.process_time()
        false += detect_needle(free, truth0["pixel_mm"]).found
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    e = np.array(errors)
    hit = e <= 2.0
    z = np.array(z2)
    ms, ms_cpu = 1e3 * np.array(times), 1e3 * np.array(cpu)
    n = args.frames
    body = (f"Load average at the start: {load:.1f} on {os.cpu_count()} cores (wall-clock figures are "
            "shared; the CPU time of this single-threaded process is its own cost).\n\n"
            f"Simulator (twin): {fps:.1f} frames/s of 512 × 512 with a needle by the wall clock, {fps_cpu:.1f} "
            f"by CPU time (target ≥ 30: {'met' if fps_cpu >= 30 else 'NOT met'} by CPU time).\n\n"
            f"Detector on {n} frames with a needle in plane and {n} without, 512 × 512, pixel 0.1–0.25 mm, "
            f"benchmark generator seed {args.seed}:\n\n"
            "| figure | value | target |\n|---|---|---|\n"
            f"| median tip error (found) | {np.median(e[hit]):.2f} mm | ≤ 0.7 mm |\n"
            f"| found (tip within 2 mm) | {100 * hit.mean():.1f} % | ≥ 95 % |\n"
            f"| found with the tip beyond 2 mm | {100 * (np.isfinite(e) & ~hit).mean():.1f} % | |\n"
            f"| false detections (needle-free) | {100 * false / n:.1f} % | ≤ 2 % |\n"
            f"| CPU time per frame, median / 95th pct | {np.median(ms_cpu):.1f} / {np.percentile(ms_cpu, 95):.1f} ms "
            "| ≤ 30 ms |\n"
            f"| wall time per frame, median / 95th pct | {np.median(ms):.1f} / {np.percentile(ms, 95):.1f} ms | |\n"
            f"| tip z² ≤ 5.99 (covariance, 95 %) | {100 * np.mean(z[np.isfinite(z)] <= 5.99):.1f} % | 95 % |\n"
            f"\nThe {sum(misses.values())} missed needle frames (not found, or the tip beyond 2 mm):\n\n"
            "| why | frames |\n|---|---|\n"
            + "".join(f"| {k} | {v} |\n" for k, v in misses.most_common()))
    print(body)
    if not args.no_record:
        record("TRUS frames and needle detection", f"python bench/imaging.py --frames {n} --seed {args.seed}", body)


if __name__ == "__main__":
    main()
