"""The ST PLC (plc/ run by trusbot.st) against the Python PLC: build time, cycle time, calibration.

Run: ``python bench/plc.py`` (about 3 min on 2 cores). Measures

- parsing plc/ with blark, cold (an empty parse cache, a fresh process) and warm (the cache
  filled), compiling it to Python, and building one :class:`~trusbot.sim.st_plc.StPlc`;
- the computing time of one PLC cycle (5 ms task) of each PLC while the ADS driver homes the
  twin and makes 30 moves;
- ``trusbot sim --plc python|st`` (speed 20, seed 7, scenarios ideal and paper) with a fresh
  ``trusbot collect stage --stage top`` of the 288-pose radial protocol and
  ``trusbot calibrate stage`` (InfoPSO, the default): the residual and the errors found, per
  PLC, and the twin's true errors.
"""

from __future__ import annotations

import json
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

from trusbot.drivers.ads import AdsRobot
from trusbot.sim import make_plc
from trusbot.st.compiler import compile_program
from trusbot.st.runtime import NATIVE_BLOCKS
from trusbot.st.library import Ton
from trusbot.st.source import load_units
from trusbot.twin.robot import VirtualRobot

CLI = [sys.executable, "-m", "trusbot"]


def _parse_s(cache: str) -> float:
    code = "import time; t = time.perf_counter(); from trusbot.st.source import load_units; load_units(); " \
           "print(time.perf_counter() - t)"
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, "XDG_CACHE_HOME": cache},
                         capture_output=True, text=True, check=True)
    return float(out.stdout.strip())


def _cycles(kind: str) -> np.ndarray:
    plc = make_plc(kind, VirtualRobot(rng=3), time_scale=20.0, watchdog_timeout_s=3.0)
    times: list[float] = []
    inner = plc._cycle

    def timed(now, dt):
        t = time.perf_counter()
        inner(now, dt)
        times.append(time.perf_counter() - t)

    plc._cycle = timed  # type: ignore[method-assign]
    with plc, AdsRobot(plc.url, watchdog_timeout_s=3.0) as robot:
        robot.home()
        rng = np.random.default_rng(0)
        for _ in range(30):
            q = robot.read_joints()
            q[2:6] += rng.uniform(-0.05, 0.05, 4)
            q[3], q[5] = q[2] + np.radians(40.0), q[4] + np.radians(40.0)
            robot.move_joints(q)
    return np.asarray(times)


def _calibrate(kind: str, scenario: str, work: Path) -> dict:
    sim = subprocess.Popen([*CLI, "sim", "--plc", kind, "--ads-port", "0", "--igtl-port", "0", "--speed", "20",
                            "--seed", "7", "--scenario", scenario, "--rate-hz", "100", "--watchdog-s", "3"],
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        ads, igtl = sim.stdout.readline().strip(), sim.stdout.readline().strip()
        out = work / f"top-{kind}-{scenario}.csv"
        t = time.perf_counter()
        subprocess.run([*CLI, "collect", "stage", "--stage", "top", "--robot", ads, "--tracker", igtl,
                        "--protocol", "radial", "--out", str(out), "--settle-s", "0", "--samples", "3"],
                       check=True, capture_output=True, text=True, timeout=900)
        collect_s = time.perf_counter() - t
    finally:
        sim.send_signal(signal.SIGTERM)
        sim.wait(timeout=20)
    r = subprocess.run([*CLI, "calibrate", "stage", "--stage", "top", "--json", str(out)],
                       check=True, capture_output=True, text=True, timeout=600)
    result = json.loads(r.stdout)
    result["collect_s"] = collect_s
    return result


def main() -> None:
    with tempfile.TemporaryDirectory() as cache:
        cold = _parse_s(cache)
        warm = _parse_s(cache)
    units = load_units()
    t = time.perf_counter()
    compile_program(units, {"TON": Ton, **NATIVE_BLOCKS})
    compile_s = time.perf_counter() - t
    t = time.perf_counter()
    make_plc("st", VirtualRobot(rng=3)).close()
    build_s = time.perf_counter() - t
    lines = sum(len(p.read_text().splitlines()) for p in {u.path for u in units})
    rows = []
    for kind in ("python", "st"):
        c = _cycles(kind) * 1e3
        rows.append(f"| {kind} | {len(c)} | {np.median(c):.3f} ms | {np.percentile(c, 99):.3f} ms | {c.max():.2f} ms |")
    tables = []
    for scenario in ("ideal", "paper"):
        with tempfile.TemporaryDirectory() as work:
            cal = {kind: _calibrate(kind, scenario, Path(work)) for kind in ("python", "st")}
        truth = VirtualRobot(rng=7, scenario=scenario)
        truth.home()
        true_top = truth.true_calibration.top
        names = list(cal["python"]["parameters"])
        table = [f"Scenario {scenario}:", "", "| | " + " | ".join(names) + " | residual (average error) | collect |",
                 "|---" * (len(names) + 3) + "|"]
        for kind in ("python", "st"):
            p = cal[kind]["parameters"]
            table.append(f"| {kind} PLC | " + " | ".join(f"{p[k]:.5f}" for k in names)
                         + f" | {cal[kind]['average_error_mm']:.4f} mm | {cal[kind]['collect_s']:.0f} s |")
        table.append("| twin's truth | " + " | ".join(f"{getattr(true_top, k):.5f}" for k in names) + " | | |")
        diff = max(abs(cal["python"]["parameters"][k] - cal["st"]["parameters"][k]) for k in names)
        table += ["", f"Largest difference between the two PLCs' errors: {diff:.2e}; residual before "
                  f"calibration {cal['python']['initial_error_mm']:.3f} mm."]
        tables.append("\n".join(table))
    body = f"""
### Building the program

| step | time |
|---|---|
| parse plc/ with blark {_blark_version()}, cold (empty cache, fresh process; {lines} lines in {len({u.path for u in units})} files) | {cold:.1f} s |
| parse, warm (the content-addressed cache) | {warm:.2f} s |
| compile the parse tree to Python | {compile_s * 1e3:.0f} ms |
| build one StPlc (warm: parse cache + compile + instantiate) | {build_s * 1e3:.0f} ms |

### One PLC cycle's computing time (5 ms task; homing and 30 moves through AdsRobot)

| PLC | cycles | median | 99th percentile | max |
|---|---|---|---|---|
{chr(10).join(rows)}

### `trusbot sim --plc python|st` calibrated by a fresh `collect` (top stage, radial, 288 poses)

`trusbot sim --plc KIND --speed 20 --seed 7 --scenario SCENARIO --rate-hz 100 --watchdog-s 3`, then
`trusbot collect stage --stage top --robot ADS --tracker IGTL --protocol radial --out top.csv --settle-s 0
--samples 3` and `trusbot calibrate stage --stage top --json top.csv` (InfoPSO). Errors in mm and rad.
The paper scenario's unmodeled effects leave the paper's residual (its Table 2: 1.50 mm top).

{(chr(10) * 2).join(tables)}

(The truth shown is the twin's after a homing in this process; each sim's homing draws its own
sub-count phase of the disc switches, so δθ may differ by up to one count, 1.8e-5 rad.)
"""
    record("ST PLC", "python bench/plc.py", body)


def _blark_version() -> str:
    import blark
    return blark.__version__


if __name__ == "__main__":
    main()
