"""``simulate stage|assembly`` and ``design-poses``: measurements from the twin, and poses.

``simulate probe|needle`` (the serial parts) live in :mod:`._serial`."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from ..errors import TrusbotError
from ..io.measurements import measurement_tags
from ..params import STAGE_NAMES
from ..twin import SCENARIOS
from ._common import (EXIT_OK, TRACKER_SIGMA_HELP, TRUTH_HELP, add_command, add_group, add_tracker_sigma,
                      calibration_used, count, geometry, load_params, number, print_json, seed,
                      simulation_robot)
from ._files import input_file, output_file


def register(commands: argparse._SubParsersAction) -> None:
    kinds = add_group(commands, "simulate", help="measurements from the digital twin")
    s = add_command(kinds, "stage", _cmd_simulate_stage, logs=True,
                    help="one stage's tip positions (the 288-pose radial protocol by default)")
    s.add_argument("--stage", choices=STAGE_NAMES, default="top", help="which stage (default top)")
    input_file(s, "--poses", metavar="CSV", help="run these poses (design-poses output, "
                   "or x_mm,y_mm targets) instead of the 288-pose protocol")
    _twin_options(s)
    s = add_command(kinds, "assembly", _cmd_simulate_assembly, logs=True,
                    help="needle-tip positions of the assembled robot (stage pairs)")
    s.add_argument("--protocol", choices=("calibration", "verification"), default="calibration",
                   help="the 141-pair calibration grid (default) or the 100 verification pairs")
    input_file(s, "--params", metavar="CAL",
               help="calibration the twin's controller commands with (default: nominal model)")
    _twin_options(s)
    from .register import add_simulate_fiducials
    add_simulate_fiducials(kinds, _twin_options)
    from ._serial import add_simulate_serial
    add_simulate_serial(kinds, _twin_options)

    s = add_command(commands, "design-poses", _cmd_design_poses, logs=True,
                    help="choose N calibration poses that determine the model best")
    s.add_argument("--stage", choices=STAGE_NAMES, required=True, help="which stage")
    s.add_argument("--n", type=_design_count, help="number of poses to choose (1 to 1000, about 25 ms a "
                   "pose; trusbot.calibration.design.MAX_DESIGN_POSES)")
    s.add_argument("--criterion", choices=("I", "D", "A"), default="I",
                   help="I: best prediction over the workspace (default); D: log det; A: trace")
    s.add_argument("--sigma-mm", type=_finite, default=0.015,
                   help=f"{TRACKER_SIGMA_HELP} to design against; larger for a stage with "
                        "unmodeled errors; in [1e-4, 10], default 0.015)")
    s.add_argument("--joint-sigma-rad", type=_finite, default=0.0,
                   help="joint-angle noise (encoder, backlash) to design against (rad, in "
                        "[0, 0.1], default 0)")
    s.add_argument("--approach-deg", type=number(0, 10, unit="deg"), default=2.0,
                   help="run each pose approached from this much lower on both discs "
                        "(deg, in [0, 10], default 2)")
    output_file(s, "--out", metavar="CSV", help="write the poses here (default: stdout)")
    input_file(s, "--evaluate", metavar="CSV", help="report on an existing pose file instead")
    s.add_argument("--json", action="store_true", help="print JSON instead of a summary")


def _design_count(text: str) -> int:
    """``--n``: an integer (its range, with the message naming it, is design-poses' own check)."""
    return count(-2**31, 2**31)(text)


#: ``--sigma-mm``, ``--joint-sigma-rad``: finite numbers (design.check_noise bounds them).
_finite = number(-math.inf, math.inf)


def _twin_options(s: argparse.ArgumentParser) -> None:
    output_file(s, "--out", required=True, metavar="CSV", help="measurement file to write")
    s.add_argument("--seed", type=seed, default=0,
                   help="seed of the twin's random errors and tracker noise (default 0)")
    s.add_argument("--scenario", choices=tuple(SCENARIOS), default="paper",
                   help="unmodeled effects of the twin (default paper: as in the paper's data)")
    add_tracker_sigma(s)
    input_file(s, "--truth", metavar="CAL", help=TRUTH_HELP)



def _cmd_simulate_stage(args: argparse.Namespace) -> int:
    from ..io import write_stage_csv
    from ..protocols import read_stage_protocol, single_stage_protocol
    from ..twin import run_stage_protocol
    robot = simulation_robot(args, f"stage {args.stage}")
    protocol = (read_stage_protocol(args.poses) if args.poses
                else single_stage_protocol(geometry=robot.geometry.stage(args.stage)))
    data = run_stage_protocol(robot, args.stage, protocol)
    poses = f"poses:{Path(args.poses).name}" if args.poses else "radial"
    write_stage_csv(args.out, data, tags=measurement_tags(
        "stage", stage=args.stage, protocol=poses, **_twin_tags(args)))
    _wrote(args, len(data))
    return EXIT_OK


def _cmd_simulate_assembly(args: argparse.Namespace) -> int:
    from ..io import write_assembly_csv
    from ..protocols import assembly_protocol, verification_protocol
    from ..twin import run_assembly_protocol
    robot = simulation_robot(args, f"assembly {args.protocol}")
    protocol = assembly_protocol() if args.protocol == "calibration" else verification_protocol()
    loaded = load_params(args.params, geometry(args))
    calibration_used(loaded, ["stages.top", "stages.bottom"], "simulate assembly")
    data = run_assembly_protocol(robot, protocol, loaded.calibration)
    write_assembly_csv(args.out, data, tags=measurement_tags(
        "assembly", protocol="pairs" if args.protocol == "calibration" else "verification",
        **_twin_tags(args)))
    print(f"trusbot: the twin's controller commanded with {loaded.source.describe()}", file=sys.stderr)
    _wrote(args, len(data))
    return EXIT_OK


def _twin_tags(args: argparse.Namespace) -> dict[str, str]:
    """What made the data: the twin, its scenario, seed and truth (for the file's tag line)."""
    return {"source": "twin", "scenario": args.scenario, "seed": str(args.seed),
            "truth": Path(args.truth).name if args.truth else "paper_table5"}


def _wrote(args: argparse.Namespace, rows: int) -> None:
    print(f"wrote {rows} rows to {args.out} (scenario {args.scenario}, seed {args.seed})",
          file=sys.stderr)


def _cmd_design_poses(args: argparse.Namespace) -> int:
    from ..calibration.design import (MAX_DESIGN_POSES, check_noise, check_poses, design_poses,
                                      evaluate_poses)
    from ..errors import ConfigError, DataFileError
    from ..io import format_table, write_table
    from ..protocols import read_stage_protocol, stage_protocol_columns
    if args.evaluate and args.out:
        raise TrusbotError("--out writes designed poses; with --evaluate nothing is written "
                           "(give one of --n, --evaluate)")
    if not args.evaluate and not (args.n is not None and 1 <= args.n <= MAX_DESIGN_POSES):
        raise TrusbotError(f"design-poses needs --n N in [1, {MAX_DESIGN_POSES}] (or --evaluate CSV)"
                           + (f", not {args.n}" if args.n is not None else ""))
    check_noise(args.sigma_mm, args.joint_sigma_rad, names=("--sigma-mm", "--joint-sigma-rad"))
    stage_geometry = geometry(args).stage(args.stage)
    cols = None
    if args.evaluate:
        joints = read_stage_protocol(args.evaluate).commanded_joints(stage_geometry,
                                                                     stage_name=args.stage)
        try:
            check_poses(joints, stage_geometry)
        except ConfigError as exc:
            raise DataFileError(args.evaluate, f"{exc} (pose k is data row k after the header)") from None
        label = f"poses of {args.evaluate}"
    else:
        design = design_poses(args.n, stage_geometry, criterion=args.criterion,
                              sigma_mm=args.sigma_mm, joint_sigma_rad=args.joint_sigma_rad)
        joints = design.joints
        label = f"{args.n} {args.criterion}-optimal poses"
        cols = stage_protocol_columns(joints, design.points, math.radians(args.approach_deg))
    doc = evaluate_poses(joints, stage_geometry, criterion=args.criterion, sigma_mm=args.sigma_mm,
                         joint_sigma_rad=args.joint_sigma_rad)
    if args.out and cols is not None:
        write_table(args.out, cols)
    obs = doc.observability
    if args.json:
        print_json(doc.to_dict())
        return EXIT_OK
    if cols is not None and not args.out:
        sys.stdout.write(format_table(cols))
    print(f"{label}: {args.criterion}-criterion {doc.value:.4g} (288-pose radial protocol: "
          f"{doc.protocol_288_value:.4g}); condition number {obs.condition_number:.3g}, "
          f"O1 {obs.o1:.3g}", file=sys.stderr)
    if obs.warning():
        print(f"warning: {obs.warning()}", file=sys.stderr)
    if args.out:
        print(f"wrote {args.out}", file=sys.stderr)
    return EXIT_OK
