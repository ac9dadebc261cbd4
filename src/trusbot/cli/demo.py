"""``demo``: the paper's whole experiment on the twin, with a report."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..twin import SCENARIOS
from ._common import EXIT_OK, add_command, geometry, seed
from ._files import output_folder


def _demo_files() -> tuple[str, ...]:
    from ..report.demo import DEMO_FILES
    return DEMO_FILES


def register(commands: argparse._SubParsersAction) -> None:
    s = add_command(commands, "demo", _cmd_demo, logs=True,
                    help="the paper's whole experiment on the twin, with a report")
    output_folder(s, "--out", default="trusbot-demo", metavar="DIR", holds=_demo_files,
                   help="folder for report.html, figures and results.json (default trusbot-demo)")
    s.add_argument("--seed", type=seed, default=0, help="seed of the whole experiment (default 0)")
    s.add_argument("--scenario", choices=tuple(SCENARIOS), default="paper",
                   help="unmodeled effects of the twin (default paper)")
    s.add_argument("--quick", action="store_true", help="smaller swarms (for tests)")
    s.add_argument("--force", action="store_true",
                   help="replace the files of an earlier report in --out (refused without it)")


def _cmd_demo(args: argparse.Namespace) -> int:
    import time

    from ..report.demo import DEMO_STEPS, check_demo_folder, run_demo
    check_demo_folder(args.out, force=args.force)  # its files against the inputs: trusbot.cli._files
    t0 = time.perf_counter()
    bar = None
    if sys.stderr.isatty():
        from tqdm import tqdm
        bar = tqdm(total=len(DEMO_STEPS), desc="demo", file=sys.stderr, leave=False)

    def progress(done: int, total: int) -> None:
        if bar is not None:
            if done < total:
                bar.set_description(DEMO_STEPS[done], refresh=False)
            bar.update(done - bar.n)
        elif done < total:
            print(f"[{done + 1}/{total}] {DEMO_STEPS[done]}", file=sys.stderr)
    try:
        r = run_demo(args.out, rng=args.seed, scenario=args.scenario, quick=args.quick,
                     geometry=geometry(args), progress=progress, force=args.force)
    finally:
        if bar is not None:
            bar.close()
    from ..report.summary import demo_summary
    print(f"\ntrusbot demo: scenario {args.scenario}, seed {args.seed}, "
          f"{time.perf_counter() - t0:.1f} s")
    print(demo_summary(r))
    print(f"\nreport: {Path(args.out) / 'report.html'}")
    return EXIT_OK
