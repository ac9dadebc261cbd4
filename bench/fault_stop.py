"""From a fault to the STOP at the PLC: how long the ADS driver takes to see each injected fault
and to have its STOP acknowledged by the PLC.

Run: ``python bench/fault_stop.py [--runs N]``. In process, on loopback: the Python PLC of
``trusbot sim`` at twice real time, the ADS driver with its defaults (watchdog timeout 0.3 s for
the stale-watchdog row, frozen_s 0.15 s for the frozen row). Per fault and run, a move is under way
when the fault strikes; the times are from :attr:`AdsRobot.stops` and the injector's record of when
each fault struck (``time.monotonic``, one clock).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _record import record

from trusbot.drivers.ads import AdsRobot
from trusbot.errors import TrusbotError
from trusbot.sim.plc import SimulatedPlc
from trusbot.twin.robot import VirtualRobot

FAULTS = ("done_early", "encoder_nan", "encoder_frozen", "ack_never", "done_never:nan",
          "plc_watchdog_stale", "link_drop")


def _one(fault: str, seed: int) -> tuple[float, float] | None:
    """(detection latency, detection-to-STOP-acknowledged), s, for one run."""
    with SimulatedPlc(VirtualRobot(rng=seed), time_scale=2.0, watchdog_timeout_s=5.0) as plc:
        plc.home_at_once()
        options = {"watchdog_timeout_s": 0.3 if fault == "plc_watchdog_stale" else 3.0, "frozen_s": 0.15}
        with AdsRobot(plc.url, **options) as r:
            q = r.read_joints()
            target = q.copy()
            if fault == "encoder_frozen":
                target[7] = 20.0
            else:
                target[2:4] += 1.5
            name, _, arg = fault.partition(":")
            struck = None
            if name in ("done_early", "ack_never", "done_never", "encoder_frozen"):
                plc.inject(name, arg=arg or None)
            try:
                r.move_joints(target, wait=False)
            except TrusbotError:
                pass
            if name in ("encoder_nan", "plc_watchdog_stale", "link_drop"):
                time.sleep(0.1)
                struck = time.monotonic()
                plc.inject(name, arg=None) if name == "encoder_nan" else plc.inject(name, refuse_s=0.2)
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline and not any(s.stop_acked for s in r.stops):
                try:
                    r.is_moving()
                except TrusbotError:
                    pass
                time.sleep(0.005)
            stop = next((s for s in r.stops if s.stop_acked), None)
            if stop is None:
                return None
            if struck is None:
                struck = next(t for f, t in plc.injector.fired if f == name)
            first = min(s.detected for s in r.stops)  # a link loss is detected before it can stop
            return first - struck, stop.stop_acked - first


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=8)
    args = parser.parse_args()
    rows = []
    for fault in FAULTS:
        res = [x for x in (_one(fault, seed) for seed in range(args.runs)) if x is not None]
        det = np.array([d for d, _ in res]) * 1e3
        stop = np.array([s for _, s in res]) * 1e3
        rows.append(f"| `{fault}` | {len(res)}/{args.runs} | {np.median(det):.1f} ms | {det.max():.1f} ms | "
                    f"{np.median(stop):.1f} ms | {stop.max():.1f} ms |")
        print(rows[-1], flush=True)
    body = ("Each fault strikes during a move; *detection* is from the fault to the driver's "
            "detection of it, *to the STOP* from detection to the PLC's acknowledgement of the STOP "
            "(the command taken, the axes stopping in that PLC cycle). A stale watchdog is detected "
            "after its 0.3-s timeout by design, a missing acknowledgement after the 2-s ack timeout, a "
            "frozen encoder after frozen_s = 0.15 s; a dropped link after its reply timeout (1 s, the link's "
            "socket gone), and its STOP goes out when the link is back (0.2 s refused, then reconnection "
            "with backoff).\n\n"
            "| fault | runs stopped | detection, median | max | to the STOP acknowledged, median | max |\n"
            "|---|---|---|---|---|---|\n" + "\n".join(rows))
    record("Fault to STOP", f"python bench/fault_stop.py --runs {args.runs}", body)


if __name__ == "__main__":
    main()
