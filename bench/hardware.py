"""Hardware path timings: ADS round trip, command-to-motion latency, time per collected pose.

Run: ``python bench/hardware.py``. Starts ``trusbot sim`` (real time, speed 1) in its own
process on loopback, drives it with the ADS driver and collects the 24 designed poses of
``tests/hardware/data/top-24-design.csv`` over ADS and the OpenIGTLink tracker stream.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _record import record

from trusbot.collect import CollectOptions, collect_stage, stage_protocol_named
from trusbot.drivers.ads import AdsRobot
from trusbot.trackers.igtl import IgtlTracker

POSES = Path(__file__).parents[1] / "tests" / "hardware" / "data" / "top-24-design.csv"


def _pct(x: list[float]) -> str:
    ms = np.asarray(x) * 1e3
    return f"{np.percentile(ms, 50):.2f} ms | {np.percentile(ms, 99):.2f} ms | {ms.max():.2f} ms"


def main() -> None:
    sim = subprocess.Popen([sys.executable, "-m", "trusbot", "sim", "--ads-port", "0", "--igtl-port", "0",
                            "--scenario", "ideal", "--seed", "3"], stdout=subprocess.PIPE,
                           stderr=subprocess.DEVNULL, text=True)
    try:
        ads, igtl = sim.stdout.readline().strip(), sim.stdout.readline().strip()
        robot = AdsRobot(ads)
        t0 = time.perf_counter()
        robot.home()
        homing_s = time.perf_counter() - t0
        single, summed = [], []
        for _ in range(1000):
            t = time.perf_counter()
            robot.read_joints()
            single.append(time.perf_counter() - t)
        for _ in range(1000):
            t = time.perf_counter()
            robot.status()
            summed.append(time.perf_counter() - t)
        ack, motion = [], []
        q0 = robot.read_joints()
        for k in range(20):
            q = q0.copy()
            q[2:4] += 0.05 if k % 2 == 0 else 0.0
            start = robot.read_joints()
            t = time.perf_counter()
            robot.move_joints(q, wait=False)
            ack.append(time.perf_counter() - t)
            while np.array_equal(robot.read_joints(), start):
                pass
            motion.append(time.perf_counter() - t)
            robot.wait()
        robot.close()
        protocol, tag = stage_protocol_named(str(POSES))
        rows = []
        for opts in (CollectOptions(), CollectOptions(settle_s=0.0, samples=3)):
            robot = AdsRobot(ads)
            with tempfile.TemporaryDirectory() as d, IgtlTracker(igtl) as tracker:
                res = collect_stage(robot, tracker, "top", protocol, Path(d) / "top.csv", protocol_tag=tag,
                                    options=opts)
            robot.close()
            rows.append(f"| settle {opts.settle_s:g} s, {opts.samples} samples at 50 Hz | "
                        f"{res.taken} | {res.seconds:.1f} s | {res.seconds_per_pose:.3f} s |")
    finally:
        sim.send_signal(signal.SIGTERM)
        sim.wait(timeout=10)
    body = f"""ADS over loopback to `trusbot sim` in its own process (pyads {__import__('pyads').__version__}, adslib),
PLC task cycle 5 ms, twin in real time (speed 1).

| ADS request | p50 | p99 | max |
|---|---|---|---|
| one read by handle (`aActualPos`, 64 bytes), 1000× | {_pct(single)} |
| status: one ADS sum read of 13 variables, 1000× | {_pct(summed)} |
| MOVE sent and acknowledged (`move_joints(wait=False)` returns), 20× | {_pct(ack)} |
| command to motion: `move_joints` called until the encoders change, 20× | {_pct(motion)} |

Homing (needle first, then all axes to their switches and home), real time: {homing_s:.1f} s.

Time per collected pose (24 designed poses of the top stage, over ADS + the OpenIGTLink stream):

| per pose | poses | total | per pose |
|---|---|---|---|
{chr(10).join(rows)}
"""
    record("Hardware path (ADS, collect)", "python bench/hardware.py", body)


if __name__ == "__main__":
    main()
