"""``demo``: the paper's whole experiment on the twin, with a report."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ._common import EXIT_OK, add_command, geometry


def register(commands: argparse._SubParsersAction) -> None:
    s = add_command(commands, "demo", _cmd_demo, logs=True,
                    help="the paper's whole experiment on the twin, with a report")
    s.add_argument("--out", default="trusbot-demo", metavar="DIR",
                   help="folder for report.html, figures and results.json (default trusbot-demo)")
    s.add_argument("--seed", type=int, default=0, help="seed of the whole experiment (default 0)")
    s.add_argument("--scenario", choices=("paper", "ideal"), default="paper",
                   help="unmodeled effects of the twin (default paper)")
    s.add_argument("--quick", action="store_true", help="smaller swarms (for tests)")
    s.add_argument("--force", action="store_true",
                   help="replace the files of an earlier report in --out (refused without it)")


def _cmd_demo(args: argparse.Namespace) -> int:
    import time

    from ..report.demo import DEMO_STEPS, check_demo_folder, run_demo
    check_demo_folder(args.out, force=args.force, inputs={"--config": args.config})
    t0 = time.perf_counter()
    bar = None
    if sys.stderr.isatty():
        from tqdm import tqdm
        bar = tqdm(total=len(DEMO_STEPS), desc="demo", file=sys.stderr, leave=False)
    state = {"n": 0}

    def step(name: str) -> None:
        if bar is not None:
            bar.set_description(name)
            if state["n"]:
                bar.update(1)
        else:
            print(f"[{state['n'] + 1}/{len(DEMO_STEPS)}] {name}", file=sys.stderr)
        state["n"] += 1
    try:
        r = run_demo(args.out, seed=args.seed, scenario=args.scenario, quick=args.quick,
                     geometry=geometry(args), step=step, force=args.force)
    finally:
        if bar is not None:
            bar.close()
    t2 = r["tables_2_3"]
    v = r["verification"]["ours"]["infopso"]
    print(f"\ntrusbot demo: scenario {args.scenario}, seed {args.seed}, "
          f"{time.perf_counter() - t0:.1f} s")
    print(f"{'':34s}{'ours':>18s}{'paper':>18s}")
    for stage, paper in (("top", "2.778 -> 1.499"), ("bottom", "1.543 -> 0.975")):
        o = t2[stage]["ours"]["infopso"]
        print(f"{stage + ' stage error (InfoPSO)':34s}{o['initial_error_mm']:8.3f} -> "
              f"{o['average_error_mm']:5.3f}{paper:>18s}")
    for stage in ("top", "bottom"):
        flags = " ".join(f"{m}:{'ok' if row['physical'] else 'UNPHYSICAL'}"
                         for m, row in t2[stage]["ours"].items())
        print(f"{stage + ' stage lengths':34s}{flags}")
    for i, paper in enumerate(("1.497 -> 0.963", "2.654 -> 1.846")):
        label = f"verification z = {v['z_mm'][i]:.0f} mm"
        print(f"{label:34s}{v['original_error_mm'][i]:8.3f} -> "
              f"{v['modified_error_mm'][i]:5.3f}{paper:>18s}")
    ins = r["insertion"]["runs"]["calibrated"]
    print(f"{'planned insertion tip error':34s}{ins['tip_error_mm']:14.3f} mm")
    print(f"\nreport: {Path(args.out) / 'report.html'}")
    return EXIT_OK
