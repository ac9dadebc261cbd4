"""How long ``trusbot demo`` takes (issue 5 target: under 60 s on a 2-core machine).

Run: ``python bench/demo.py``. Times the whole demo (default settings, scenario paper,
seed 0) in a temporary folder, three times, and records the steps' times of the last run.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _record import record  # noqa: E402

from trusbot.report.demo import run_demo  # noqa: E402


def main() -> None:
    walls = []
    for _ in range(3):
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            r = run_demo(Path(d) / "demo")
            walls.append(time.perf_counter() - t0)
    steps = ", ".join(f"{k} {v:.2f} s" for k, v in r["timing_s"].items())
    body = (f"Whole demo (write report, figures, data): {min(walls):.1f} s best, {max(walls):.1f} s worst "
            f"of 3 runs (target < 60 s: {'met' if max(walls) < 60 else 'NOT met'}).\n\n"
            f"Steps of the last run: {steps}.\n")
    record("Demo duration", "python bench/demo.py", body)


if __name__ == "__main__":
    main()
