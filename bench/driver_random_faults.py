"""The ADS driver under random faults: a random injected fault at a random moment of a random move.

Run: ``python bench/driver_random_faults.py [--runs N] [--seed S]``. In process, on loopback: one
Python PLC of ``trusbot sim`` at twice real time, one driver; between runs the faults are cleared,
the robot reset and homed at once. Per run it checks, against the twin's true axes (not the
driver's word):

- **no false arrival**: ``move_joints(wait=True)`` that returns leaves every axis within one count
  of its target;
- **no motion after a fault**: after a raise the axes are still within 3 s (a dropped link: once it
  is back) and stay still;
- **no hang**: every run ends within its bound;
- **recovery**: ``reset()`` and homing make the next move arrive.
"""

from __future__ import annotations

import argparse
import collections
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _record import record

from trusbot.drivers.ads import AdsRobot
from trusbot.errors import DriverLinkError, TrusbotError
from trusbot.sim.plc import SimulatedPlc
from trusbot.twin.robot import VirtualRobot

ARMED = [("panel_stop", None), ("hmi_stop", None), ("done_early", None), ("moving_flag_late", "60"),
         ("ack_never", None), ("done_never", None), ("done_never", "nan"), ("done_never", "huge"),
         ("done_never", "negative"), ("drive_fault", None), ("none", None)]
DURING = [("encoder_nan", None), ("encoder_inf", None), ("encoder_negative", None),
          ("encoder_frozen", None), ("encoder_nan", "theta_t2_rad"), ("plc_watchdog_stale", None),
          ("link_drop", None)]


def _still(plc, within_s: float) -> float | None:
    """Seconds until the twin's axes stand still (None: not within ``within_s``)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < within_s:
        if not plc.robot.is_moving():
            return time.monotonic() - t0
        time.sleep(0.005)
    return None


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    counts: collections.Counter = collections.Counter()
    outcomes: collections.Counter = collections.Counter()
    false_arrivals = moved_after = hangs = unrecovered = 0
    still_s: list[float] = []
    t_start = time.monotonic()
    with SimulatedPlc(VirtualRobot(rng=args.seed), time_scale=2.0, watchdog_timeout_s=10.0) as plc:
        plc.home_at_once()
        with AdsRobot(plc.url, watchdog_timeout_s=0.5, frozen_s=0.2, move_margin_s=0.5) as r:
            for _ in range(args.runs):
                pool = ARMED if rng.random() < 0.6 else DURING
                fault, arg = pool[rng.integers(len(pool))]
                counts[fault if arg is None else f"{fault}:{arg}"] += 1
                q = plc.robot.read_joints()  # the twin's: the driver's own read is what is under test
                target = q.copy()
                if rng.random() < 0.3:
                    target[7] = float(rng.uniform(5.0, 20.0)) if q[7] < 1.0 else 0.0
                else:
                    target[7] = 0.0 if q[7] > 0 else 0.0
                    if q[7] > 1e-6:  # the needle out first (its own move)
                        r.move_joints(target)
                        q = r.read_joints()
                        target = q.copy()
                    target[2:4] += float(rng.uniform(-0.6, 0.6))
                    target[4:6] += float(rng.uniform(-0.6, 0.6))
                if fault != "none" and pool is ARMED:
                    plc.inject(fault, arg=arg) if fault != "drive_fault" else plc.inject(fault, axis=3)
                t0 = time.monotonic()
                error: Exception | None = None
                try:
                    r.move_joints(target, wait=False)
                    if pool is DURING:
                        time.sleep(float(rng.uniform(0.0, 0.3)))  # a random moment of the move
                        if fault == "link_drop":
                            plc.inject("link_drop", refuse_s=float(rng.uniform(0.05, 0.5)))
                        elif fault == "plc_watchdog_stale":
                            plc.inject(fault)
                        else:
                            plc.inject(fault, arg=arg)
                    r.wait()
                except TrusbotError as exc:
                    error = exc
                if time.monotonic() - t0 > 30.0:
                    hangs += 1
                outcomes[type(error).__name__ if error else "arrived"] += 1
                if error is None:
                    true = plc.robot.read_joints()
                    if np.any(np.abs(true - target) > 1.01 * plc.robot.drive.resolution() + 1e-12):
                        false_arrivals += 1
                else:
                    s = _still(plc, 3.0 if fault != "link_drop" else 6.0)
                    if s is None:
                        moved_after += 1
                    else:
                        still_s.append(s)
                        q_still = plc.robot.read_joints()
                        time.sleep(0.05)
                        if np.any(plc.robot.read_joints() != q_still):
                            moved_after += 1
                # recovery: faults cleared, reset, homed; the next move arrives
                plc.clear_faults()
                deadline = time.monotonic() + 15.0
                while True:  # a link dropped while idle is found by the next request: reset once it is back
                    try:
                        r.reset()
                        plc.home_at_once()
                        check = r.read_joints()
                        check[2:4] += 0.01
                        r.move_joints(check)
                        break
                    except DriverLinkError:
                        if time.monotonic() > deadline:
                            unrecovered += 1
                            break
                        time.sleep(0.05)
                    except TrusbotError as exc:
                        unrecovered += 1
                        print("not recovered:", fault, arg, exc, file=sys.stderr)
                        break
    took = time.monotonic() - t_start
    still = np.array(still_s) * 1e3
    body = (f"{args.runs} runs (seed {args.seed}) in {took:.0f} s. Faults drawn: "
            + ", ".join(f"`{k}` {v}" for k, v in sorted(counts.items())) + ".\n\n"
            + "Outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items())) + ".\n\n"
            "| check | result |\n|---|---|\n"
            f"| moves returned as arrived with an axis off its target by more than one count | {false_arrivals} |\n"
            f"| runs with motion after the driver raised | {moved_after} |\n"
            f"| runs that did not end within 30 s | {hangs} |\n"
            f"| runs after which reset and homing did not make the next move arrive | {unrecovered} |\n"
            f"| axes still after the raise: median, max | {np.median(still):.1f} ms, {still.max():.1f} ms |\n")
    print(body)
    record("ADS driver under random faults", f"python bench/driver_random_faults.py --runs {args.runs} "
           f"--seed {args.seed}", body)


if __name__ == "__main__":
    main()
