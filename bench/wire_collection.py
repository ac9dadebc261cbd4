"""Collections over the wire on a loaded machine: is every reading of the robot at rest at its pose?

Run: ``python bench/wire_collection.py --runs 10 --hogs 4`` (about 10 min on 2 cores). Per run and
PLC (``python``, ``st``), what tests/hardware/test_collect_over_the_wire.py does: ``trusbot sim``
(speed 20, seed 7, scenario ideal, 100 Hz) with its tracker's noise off (``--sigma-mm 0``), a
``trusbot collect stage`` of the 24-pose design SIGKILLed after six poses, then resumed with
``--reset``. Each pose's reading is compared with the in-process twin's of the same seed (noise off
too): the re-homing's sub-count phase moves a reading by at most ~2 µm; a reading farther off was
taken while the stage was not at rest at its pose (a stale frame: what made the test flaky until
IgtlTracker.sample kept only frames acquired after the call). ``--hogs K`` runs K busy loops
beside it.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _record import record

ROOT = Path(__file__).resolve().parents[1]
POSES = ROOT / "tests" / "hardware" / "data" / "top-24-design.csv"
CLI = [sys.executable, "-m", "trusbot"]
OFF_UM = 3.0  # a reading farther than this from the robot's rest point was not taken at rest


def _rows(path: Path) -> int:
    try:
        return max(0, sum(1 for line in path.open() if not line.startswith("#")) - 1)
    except FileNotFoundError:
        return 0


def _points(path: Path) -> np.ndarray:
    from trusbot.io.measurements import read_stage_csv
    return np.asarray(read_stage_csv(path).xy_mm)


def wire_run(plc: str, folder: Path) -> np.ndarray:
    """The 24 readings of one killed and resumed collection over the wire, mm (24, 2)."""
    sim = subprocess.Popen([*CLI, "sim", "--ads-port", "0", "--igtl-port", "0", "--speed", "20", "--seed", "7",
                            "--scenario", "ideal", "--rate-hz", "100", "--watchdog-s", "3", "--plc", plc,
                            "--sigma-mm", "0"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    out = folder / f"{plc}.csv"
    try:
        ads, igtl = sim.stdout.readline().strip(), sim.stdout.readline().strip()
        collect = [*CLI, "collect", "stage", "--stage", "top", "--robot", ads, "--tracker", igtl, "--protocol",
                   str(POSES), "--out", str(out), "--settle-s", "0", "--samples", "3"]
        first = subprocess.Popen(collect, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 120
        while _rows(out) < 6 and first.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        first.kill()
        first.wait()
        from trusbot.drivers.ads import AdsRobot
        from trusbot.drivers.plc_interface import FAULT_WATCHDOG_BIT
        with AdsRobot(ads, watchdog_period_s=60) as observer:  # the killed client's watchdog fault
            deadline = time.monotonic() + 10
            while not observer.status().drive_fault & FAULT_WATCHDOG_BIT and time.monotonic() < deadline:
                time.sleep(0.05)
        subprocess.run([*collect, "--resume", "--reset"], capture_output=True, check=True, timeout=300)
    finally:
        sim.send_signal(signal.SIGTERM)
        sim.wait(timeout=30)
    return _points(out)


def reference(folder: Path) -> np.ndarray:
    """The in-process twin's readings of the same protocol, noise off, mm (24, 2)."""
    from trusbot.collect import CollectOptions, collect_stage, stage_protocol_named
    from trusbot.trackers.twin import TwinTracker
    from trusbot.twin import OpticalTracker
    from trusbot.twin.robot import VirtualRobot
    twin = VirtualRobot(rng=7, scenario="ideal", tracker=OpticalTracker(sigma_mm=0.0))
    protocol, tag = stage_protocol_named(str(POSES))
    collect_stage(twin, TwinTracker(twin), "top", protocol, folder / "ref.csv", protocol_tag=tag,
                  options=CollectOptions(settle_s=0, samples=3))
    return _points(folder / "ref.csv")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10, help="collections per PLC")
    ap.add_argument("--hogs", type=int, default=4, help="CPU busy loops beside the runs")
    args = ap.parse_args()
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.hogs)]
    rows, worst = [], {}
    try:
        with tempfile.TemporaryDirectory() as d:
            ref = reference(Path(d))
            for plc in ("python", "st"):
                off = []
                for k in range(args.runs):
                    run = Path(d) / f"{plc}-{k}"
                    run.mkdir()
                    off.append(np.linalg.norm(wire_run(plc, run) - ref, axis=1) * 1000.0)
                off = np.asarray(off)
                worst[plc] = float(off.max())
                bad = int((off.max(axis=1) > OFF_UM).sum())
                rows.append(f"| {plc} | {args.runs} | {bad} | {float(np.median(off)):.2f} | {off.max():.2f} |")
                print(rows[-1], flush=True)
    finally:
        for h in hogs:
            h.kill()
    load = os.getloadavg()[0]
    body = (f"{args.hogs} busy loops beside the runs (1-min load at the end {load:.1f}). A run is one "
            "collection over the wire, killed after six poses and resumed with --reset; each reading "
            "against the in-process twin's (tracker noise off on both).\n\n"
            f"| PLC | runs | runs with a reading > {OFF_UM:g} µm off | median µm | largest µm |\n"
            "|---|---|---|---|---|\n" + "\n".join(rows) + "\n\n"
            "The sub-count phase of the re-homing moves a reading by up to ~2 µm. Before IgtlTracker.sample "
            "kept only frames acquired after the call (e0a34fe), 3 of 20 such runs at 4 busy loops had a "
            "reading 16-49 µm off (a stale frame of the stage still moving).")
    record("Collection over the wire under load", f"python bench/wire_collection.py --runs {args.runs} "
           f"--hogs {args.hogs}", body)


if __name__ == "__main__":
    main()
