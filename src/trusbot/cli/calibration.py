"""``informative``, ``calibrate stage|assembly``, ``verify``: the paper's calibration.

``calibrate probe|needle`` (the serial parts) live in :mod:`._serial`."""

from __future__ import annotations

import argparse
import sys

from ..errors import TrusbotError
from ..calibration import METHODS
from ..calibration.compliance import MODELS, NOT_IDENTIFIABLE
from ..params import STAGE_NAMES
from ._common import (EXIT_BAD_INPUT, EXIT_OK, Progress, add_command, add_group, calibration_used, geometry,
                      load_params, print_json, provenance, seed, stage_of)
from ._files import figure_suffixes, input_file, output_file


def register(commands: argparse._SubParsersAction) -> None:
    s = add_command(commands, "informative", _cmd_informative,
                    help="informative values (Table 1) and the InfoPSO groups")
    s.add_argument("--json", action="store_true", help="print JSON instead of a table")
    output_file(s, "--figure", metavar="PNG", suffixes=figure_suffixes,
                help="also draw the informative values here")

    kinds = add_group(commands, "calibrate", help="identify stage errors, assembly offsets, or the "
                      "probe manipulator's and needle driver's errors")
    s = add_command(kinds, "stage", _cmd_calibrate_stage, logs=True,
                    help="one stage's eight errors from its measurements (simulate stage, collect)")
    input_file(s, "csv", metavar="CSV", help="stage measurements")
    s.add_argument("--stage", choices=STAGE_NAMES,
                   help="which stage was measured (default: the file's stage= tag)")
    input_file(s, "--params", metavar="CAL",
               help="calibration to start from; the other stage's errors are kept")
    _method_options(s)
    s = add_command(kinds, "assembly", _cmd_calibrate_assembly, logs=True,
                    help="the six assembly offsets, given both stages' errors")
    input_file(s, "csv", metavar="CSV", help="assembly measurements")
    input_file(s, "--params", metavar="CAL",
               help="calibration with both stages' errors, from 'calibrate stage' (required)")
    _method_options(s)
    from ._serial import add_calibrate_serial
    add_calibrate_serial(kinds)

    s = add_command(commands, "verify", _cmd_verify,
                    help="original vs calibrated model at z = -140 and -200 mm")
    input_file(s, "csv", metavar="CSV", help="assembly-format measurements at new positions")
    input_file(s, "--params", metavar="CAL", help="the calibration to verify (required)")
    s.add_argument("--json", action="store_true", help="print JSON instead of a table")
    output_file(s, "--figure", metavar="PNG", suffixes=figure_suffixes,
                help="boxplots by radius (Fig. 19)")


def _method_options(s: argparse.ArgumentParser) -> None:
    s.add_argument("--method", choices=METHODS, default="infopso",
                   help="InfoPSO (default), PSO, Levenberg-Marquardt or MAP (with a prior)")
    s.add_argument("--seed", type=seed, default=0, help="seed of the swarm (default 0)")
    s.add_argument("--robust", action="store_true", help="map: soft-l1 loss against outliers")
    output_file(s, "--out", metavar="CAL", help="write the calibration file")
    s.add_argument("--json", action="store_true", help="print JSON instead of a summary")
    s.add_argument("--model", choices=MODELS, default="kinematic",
                   help="kinematic (the paper's errors; default), compliance (also the load's "
                        "compliance: lm or map), or auto (the one that predicts held-out poses better "
                        "by K-fold cross-validation grouped by commanded pose)")


def _cmd_informative(args: argparse.Namespace) -> int:
    from ..calibration import informative_values
    iv = informative_values(geometry(args).top)
    if args.figure:
        from ..report.figures import informative_figure
        informative_figure(iv, args.figure)
    doc = iv.to_dict()
    if args.json:
        print_json(doc)
    else:
        # ∂f*/∂p: mm per rad for the home offsets, mm per mm for the lengths and offsets;
        # "× tolerance" is mm (the tolerance times the value), collinearity is dimensionless
        print(f"{'parameter':10s}{'unit':>8s}{'max informative':>16s}{'paper Table 1':>15s}"
              f"{'× tol. (mm)':>13s}{'collinearity':>14s}")
        for name in iv.names:
            unit = "mm/rad" if name.startswith("dtheta") else "mm/mm"
            print(f"{name:10s}{unit:>8s}{iv.maximum[name]:16.3f}{doc['paper_table1'][name]:15.1f}"
                  f"{iv.tolerance_scaled[name]:13.3f}{iv.collinearity[name]:14.1f}")
        print("groups (InfoPSO order): " + "  ".join("{" + ", ".join(g) + "}" for g in iv.groups))
    return EXIT_OK


def _options(args: argparse.Namespace):
    from ..calibration import CalibrationOptions
    return CalibrationOptions(robust=args.robust)


def _check_model(args: argparse.Namespace) -> None:
    """Refuse --model compliance with a swarm method before any work (exit 2)."""
    if args.model == "compliance" and args.method in ("pso", "infopso"):
        raise TrusbotError(f"--model compliance is fitted by lm or map; {args.method} stays kinematic "
                           "(its groups are the paper's seven errors): add --method map or lm")


def _progress(args: argparse.Namespace) -> Progress:
    return Progress(not args.json and args.method in ("pso", "infopso"), args.method)


def _cmd_calibrate_stage(args: argparse.Namespace) -> int:
    from ..calibration import calibrate_stage, with_result
    from ..io import read_stage_csv
    args.stage = stage_of(args, args.csv)
    _check_model(args)
    robot = geometry(args)
    progress = _progress(args)
    try:
        data = read_stage_csv(args.csv, geometry=robot.stage(args.stage), stage=args.stage)
        loaded = load_params(args.params, robot, args)
        result = calibrate_stage(data, args.method, geometry=robot.stage(args.stage),
                                 rng=args.seed, options=_options(args), progress=progress,
                                 model=args.model)
    finally:
        progress.close()
    return _report(args, result, with_result(loaded.calibration, args.stage, result),
                   {"csv": args.csv, "stage": args.stage, "file_tags": data.tags}, loaded)


def _cmd_calibrate_assembly(args: argparse.Namespace) -> int:
    from ..calibration import calibrate_assembly, with_result
    from ..io import read_assembly_csv
    if not args.params:
        raise TrusbotError("calibrate assembly needs --params CAL with the two stages' errors "
                           "(from 'calibrate stage')")
    _check_model(args)
    robot = geometry(args)
    progress = _progress(args)
    try:
        loaded = load_params(args.params, robot, args)
        absent = [p for p in ("stages.top", "stages.bottom") if p not in loaded.source.present]
        if absent:
            raise TrusbotError(f"calibrate assembly: --params {args.params} has no {' and no '.join(absent)}; "
                               "the assembly offsets are fitted given both stages' errors (make them "
                               "with 'calibrate stage' for each stage, the second with --params the first)")
        used = calibration_used(loaded, ["stages.top", "stages.bottom"], "calibrate assembly")
        stages = loaded.calibration
        data = read_assembly_csv(args.csv, geometry=robot)
        result = calibrate_assembly(data, stages, args.method, geometry=robot, rng=args.seed,
                                    options=_options(args), progress=progress, model=args.model)
    finally:
        progress.close()
    from ..kinematics.compliance import without_compliance
    base = stages if result.model == "compliance" else without_compliance(stages)
    return _report(args, result, with_result(base, "assembly", result),
                   {"csv": args.csv, "stages_from": used, "file_tags": data.tags}, loaded)


def _report(args: argparse.Namespace, result, cal, inputs: dict, started_from) -> int:
    from ..io import write_calibration
    from ..params import StageErrors
    if args.out:
        robot = geometry(args)
        write_calibration(args.out, cal, robot, provenance=provenance(args, robot, [args.csv], started_from))
    doc = result.to_dict()
    doc["inputs"] = inputs
    if args.json:
        print_json(doc)
        return EXIT_OK
    print(f"method {result.method}: average error {result.initial_error_mm:.4f} mm -> "
          f"{result.average_error_mm:.4f} mm in {result.seconds:.3f} s "
          f"({result.nfev} evaluations)")
    units = dict(zip(StageErrors.NAMES, StageErrors.UNITS))
    for n in doc["parameters"]:
        unit = units.get(n, "mm")  # the assembly offsets are all mm
        sd = f" ± {doc['std'][n]:.4g} {unit}" if "std" in doc else ""
        print(f"  {n:8s}{doc['parameters'][n]:12.5f} {unit}{sd}")
    if result.compliance is not None:
        cunits = dict(zip(result.compliance.NAMES, result.compliance.UNITS))
        print(f"load's compliance (load direction {result.compliance.load_direction_deg:.1f} deg):")
        for n, v in result.compliance.as_dict().items():
            unit = "" if cunits[n] == "1" else f" {cunits[n]}"
            sd = f" ± {result.std[n]:.3g}{unit}" if result.std is not None else ""
            print(f"  {n:8s}{v:12.4g}{unit}{sd}")
        print(f"  not identifiable apart: {NOT_IDENTIFIABLE}")
    if result.cross_validation is not None:
        cv = result.cross_validation
        print(f"model by {cv.k}-fold cross-validation grouped by commanded pose (held-out rms, fold sd):")
        for m in cv.models:
            print(f"  {m:11s}{cv.held_out_rms_mm[m]:9.4f} mm  ± {cv.spread_mm[m]:.4f} mm")
    if result.model_reason:
        print(f"model {result.model}: {result.model_reason}")
    elif result.model != "kinematic":
        print(f"model {result.model}")
    if result.lack_of_fit is not None:
        print(f"replicates: {result.lack_of_fit.describe()}")
    else:
        print("replicates: no repeated poses, so no pure error or lack-of-fit test")
    if result.observability is not None:
        print(result.observability.describe())
    for w in result.warnings:
        print(f"warning: {w}", file=sys.stderr)
    if args.out:
        print(f"wrote {args.out}")
    return EXIT_OK


def _cmd_verify(args: argparse.Namespace) -> int:
    from ..calibration import verify
    from ..io import read_assembly_csv
    if not args.params:
        raise TrusbotError("verify needs --params CAL (the calibration to verify)")
    robot = geometry(args)
    data = read_assembly_csv(args.csv, geometry=robot)
    loaded = load_params(args.params, robot, args)
    used = calibration_used(loaded, ["stages.top", "stages.bottom", "assembly"], "verify")
    result = verify(data, loaded.calibration, robot)
    if args.figure:
        from ..report.figures import verification_figure
        verification_figure(result, args.figure)
    doc = result.to_dict()
    doc["calibration"] = used
    if args.json:
        print_json(doc)
    else:
        print(f"calibration: {loaded.source.describe()}")
        print(f"{'z (mm)':>8s}{'original (mm)':>15s}{'modified (mm)':>15s}{'reduction':>11s}")
        for z, a, b, c in zip(doc["z_mm"], doc["original_error_mm"], doc["modified_error_mm"],
                              doc["reduction"]):
            print(f"{z:8.1f}{a:15.4f}{b:15.4f}{100 * c:10.1f}%")
    if result.worse_z_mm:
        where = ", ".join(f"{z:g}" for z in result.worse_z_mm)
        missing = loaded.source.missing(["stages.top", "stages.bottom", "assembly"])
        why = (f"{args.params} lacks {', '.join(missing)} (counted as zero)" if missing else
               f"is {args.params} a calibration of the robot that measured {args.csv}?")
        print(f"trusbot: the calibrated model is worse than the original at z = {where} mm; {why}",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    return EXIT_OK
