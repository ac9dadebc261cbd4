"""BRP: how long the first target takes, and how fast STOP and EMERGENCY are acknowledged.

Run: ``python bench/brp_latency.py [--runs N]``. On loopback, the twin in process.

- *First target*: in a fresh Python process, the time of the controller's first ``TGT_`` reply
  (plan, tip-error budget) with and without :meth:`BRPController.warm_up` (which ``BRPServer``
  calls before it listens), and of the second one.
- *ACK while planning*: a real server and a pyigtl navigator; a ``TGT_`` whose planning is held
  for 1 s (a slow plan), then EMERGENCY or STOP at once: the time from sending the command to
  its ``ACK_``, and to its STATUS; the same with nothing being planned.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _record import record

_FIRST = """
import json, time, numpy as np, pyigtl
t0 = time.perf_counter()
from trusbot.igtl import BRPController
from trusbot.twin import VirtualRobot
c = BRPController(VirtualRobot(rng=1))
warm = {warm}
t1 = time.perf_counter()
if warm:
    c.warm_up()
t2 = time.perf_counter()
for i, p in enumerate(("START_UP", "PLANNING", "CALIBRATION")):
    c.handle(pyigtl.StringMessage(p, device_name=f"CMD_{{i}}"))
    c.robot.wait()  # homing, on the twin's manual clock
    c.tick(0.1)
c.handle(pyigtl.TransformMessage(np.eye(4), device_name="CLB_9"))
c.handle(pyigtl.StringMessage("TARGETING", device_name="CMD_10"))
times = []
for k, z in enumerate((-195.0, -200.0)):
    T = np.eye(4); T[:3, 3] = [5.0, 3.0, z]
    s = time.perf_counter()
    out = c.handle(pyigtl.TransformMessage(T, device_name=f"TGT_{{k}}"))
    times.append(time.perf_counter() - s)
    assert [m for m in out if m.device_name == "TARGET"][0].code == 1
print(json.dumps({{"warm_up_s": t2 - t1, "first_s": times[0], "second_s": times[1]}}))
"""


def first_target(runs: int) -> dict[bool, list[dict]]:
    out: dict[bool, list[dict]] = {False: [], True: []}
    for _ in range(runs):
        for warm in (False, True):
            r = subprocess.run([sys.executable, "-c", _FIRST.format(warm=warm)], capture_output=True,
                               text=True, timeout=120, check=True)
            out[warm].append(json.loads(r.stdout.strip().splitlines()[-1]))
    return out


def ack_latency(runs: int) -> dict[str, list[tuple[float, float]]]:
    import threading

    import pyigtl

    import trusbot.igtl.brp as brp
    from trusbot.igtl import BRPController, BRPServer
    from trusbot.twin import VirtualRobot, WallClock

    real = brp.plan
    held = threading.Event()

    def slow_plan(*args, **kwargs):
        held.wait(1.0)  # a plan that takes 1 s
        return real(*args, **kwargs)

    results: dict[str, list[tuple[float, float]]] = {}
    for planning in (False, True):
        for urgent in ("EMERGENCY", "STOP"):
            key = f"{urgent}, {'a target being planned' if planning else 'idle'}"
            results[key] = []
            for run in range(runs):
                brp.plan = slow_plan if planning else real
                robot = VirtualRobot(rng=run, clock=WallClock(speed=400.0))
                with BRPServer(BRPController(robot), port=0, tick_s=0.005) as server:
                    nav = pyigtl.OpenIGTLinkClient("127.0.0.1", server.port)
                    deadline = time.time() + 5
                    while not nav.is_connected() and time.time() < deadline:
                        time.sleep(0.01)
                    n = 0
                    for phase in ("START_UP", "PLANNING", "CALIBRATION"):
                        n += 1
                        nav.send_message(pyigtl.StringMessage(phase, device_name=f"CMD_{n}"), wait=True)
                        nav.wait_for_message(phase, 10)
                    n += 1
                    nav.send_message(pyigtl.TransformMessage(np.eye(4), device_name=f"CLB_{n}"), wait=True)
                    nav.wait_for_message("CALIBRATION", 5)
                    n += 1
                    nav.send_message(pyigtl.StringMessage("TARGETING", device_name=f"CMD_{n}"), wait=True)
                    nav.wait_for_message("TARGETING", 5)
                    T = np.eye(4)
                    T[:3, 3] = [5.0, 3.0, -195.0]
                    held.clear()
                    n += 1
                    nav.send_message(pyigtl.TransformMessage(T, device_name=f"TGT_{n}"), wait=True)
                    time.sleep(0.05)  # the target is being planned (held) by now
                    n += 1
                    sent = time.perf_counter()
                    nav.send_message(pyigtl.StringMessage(urgent, device_name=f"CMD_{n}"), wait=True)
                    ack = nav.wait_for_message(f"ACK_{n}", 5)
                    t_ack = time.perf_counter() - sent
                    status = nav.wait_for_message(urgent, 5)
                    t_status = time.perf_counter() - sent
                    held.set()
                    nav.stop()
                    if ack is None or status is None:
                        t_ack = t_status = float("inf")
                    results[key].append((t_ack, t_status))
    brp.plan = real
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10)
    args = parser.parse_args()
    first = first_target(max(1, args.runs // 2))
    acks = ack_latency(args.runs)
    ms = 1000.0
    lines = ["| first target | runs | warm-up | first TGT_ reply, median | max | second, median |",
             "|---|---|---|---|---|---|"]
    for warm in (False, True):
        rows = first[warm]
        w = np.median([r["warm_up_s"] for r in rows]) * ms
        f = [r["first_s"] * ms for r in rows]
        s = np.median([r["second_s"] for r in rows]) * ms
        lines.append(f"| {'after warm_up()' if warm else 'cold (no warm-up)'} | {len(rows)} | "
                     f"{w:.0f} ms | {np.median(f):.0f} ms | {max(f):.0f} ms | {s:.1f} ms |")
    lines += ["", "| command | runs | to its ACK, median | max | to its STATUS, median | max |",
              "|---|---|---|---|---|---|"]
    for key, rows in acks.items():
        a = [r[0] * ms for r in rows]
        st = [r[1] * ms for r in rows]
        lines.append(f"| {key} | {len(rows)} | {np.median(a):.1f} ms | {max(a):.1f} ms | "
                     f"{np.median(st):.1f} ms | {max(st):.1f} ms |")
    body = ("The first `TGT_` waited for the tip-error budget's imports (scipy.stats): the server now "
            "warms the planner before it listens. STOP and EMERGENCY are handled by the reader, their "
            "ACK given before any driver call, while a target's planning (held 1 s here) goes on in "
            "the worker without the controller's lock.\n\n" + "\n".join(lines))
    print(body)
    record("BRP latency", f"python bench/brp_latency.py --runs {args.runs}", body)


if __name__ == "__main__":
    main()
