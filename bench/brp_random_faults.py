"""Random faults in BRP sessions over ADS: the study behind ``pytest -m slow`` (issue 19).

Run: ``python bench/brp_random_faults.py [--sessions N] [--seed S]``. In process, on loopback:
``trusbot sim``'s PLC at 100x real time, the real ADS driver, the BRP controller; one random
fault per session at a random moment (tests/hardware/brp_fault_sessions.py says what is drawn
and what is checked, from the twin's own encoders).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parents[1] / "tests"))
from _record import record
from hardware.brp_fault_sessions import run_sessions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=2026)
    args = parser.parse_args()
    tally = run_sessions(args.sessions, args.seed, limit_s=3600.0)
    body = ("Per session: START_UP (it must home whatever the last session left; after a dropped "
            "link the operator retries until the link is back), a target, one fault at a random "
            "moment, MOVE_TO_TARGET. Checked from the twin's encoders: no status 1 with the tip off "
            "target, no motion after a fault status, never the needle with the positioner, no hang. "
            "Rows: the MOVE_TO_TARGET codes per fault (1 where the fault struck where it could "
            "not matter, e.g. an encoder fault on an axis after the move).\n\n```\n"
            + tally.summary() + "\n```")
    print(body)
    record("BRP random faults over ADS", f"python bench/brp_random_faults.py --sessions {args.sessions} "
           f"--seed {args.seed}", body)


if __name__ == "__main__":
    main()
