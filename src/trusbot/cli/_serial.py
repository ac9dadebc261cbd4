"""``simulate probe|needle`` and ``calibrate probe|needle``: the serial parts.

Added to the ``simulate`` group by :mod:`.twin` and to the ``calibrate`` group by
:mod:`.calibration`; the outputs are those of ``calibrate stage`` (parameters with units and
standard deviations, initial and average error, seconds, observability, the calibration used),
plus what the data cannot determine.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import TrusbotError
from ._common import (EXIT_OK, add_command, calibration_used, geometry, load_params, number, print_json,
                      provenance,
                      simulation_robot)
from ._files import input_file, output_file

__all__ = ["add_simulate_serial", "add_calibrate_serial"]

#: The needle calibration needs the positioner (T1 and T2): these parts of ``--params``.
_POSITIONER_PARTS = ["stages.top", "stages.bottom", "assembly"]
_MARKER_TAGS = ("marker_x_mm", "marker_y_mm", "marker_z_mm")


def _marker_option(s: argparse.ArgumentParser, *, default_help: str) -> None:
    s.add_argument("--marker-mm", nargs=3, type=number(-500, 500, unit="mm"), metavar=("X", "Y", "Z"),
                   help="nominal position of the tracker marker in the probe frame {P} (mm, each in "
                        f"[-500, 500]; {default_help})")


def add_simulate_serial(kinds: argparse._SubParsersAction, twin_options) -> None:
    """``simulate probe`` and ``simulate needle`` (``twin_options`` adds --out, --seed, ...)."""
    s = add_command(kinds, "probe", _cmd_simulate_probe, logs=True,
                    help="tracker readings of a marker on the probe over a grid of probe rotations "
                         "x translations (9 x 7 x 2 = 126 poses)")
    _marker_option(s, default_help="default 25 0 40; the twin mounts it a few mm off, per seed")
    twin_options(s)
    s = add_command(kinds, "needle", _cmd_simulate_needle, logs=True,
                    help="tracker readings of the needle tip: 7 positioner poses x 6 depths (0-100 mm) "
                         "x 4 needle rotations = 168 rows")
    input_file(s, "--params", metavar="CAL",
               help="calibration the twin's controller plans the positioner poses with "
                    "(default: nominal model)")
    twin_options(s)


def add_calibrate_serial(kinds: argparse._SubParsersAction) -> None:
    """``calibrate probe`` and ``calibrate needle``."""
    from ..calibration.result import SERIAL_METHODS
    s = add_command(kinds, "probe", _cmd_calibrate_probe, logs=True,
                    help="the probe manipulator's nine errors from marker readings (simulate probe)")
    input_file(s, "csv", metavar="CSV", help="probe measurements")
    input_file(s, "--params", metavar="CAL",
               help="calibration to add the probe part to; its other parts are kept")
    _marker_option(s, default_help="default: the file's marker_*_mm tags, else 25 0 40")
    _method_options(s, SERIAL_METHODS)
    s = add_command(kinds, "needle", _cmd_calibrate_needle, logs=True,
                    help="the needle driver's six errors from needle-tip readings (simulate needle)")
    input_file(s, "csv", metavar="CSV", help="needle measurements")
    input_file(s, "--params", metavar="CAL",
               help="calibration to add the needle part to (its other parts are kept); its positioner "
                        "(stages and assembly) gives T1 and T2 for a file without the measured guide line "
                        "(ins_*, guide_* columns): required there, not used for the fit otherwise")
    _method_options(s, SERIAL_METHODS)


def _method_options(s: argparse.ArgumentParser, methods) -> None:
    s.add_argument("--method", choices=methods, default="map",
                   help="map (default): least squares with the tolerance priors, reports ± standard "
                        "deviations; lm: least squares of the identifiable parameters only")
    s.add_argument("--robust", action="store_true", help="map: soft-l1 loss against outliers")
    output_file(s, "--out", metavar="CAL", help="write the calibration file (--params plus this part)")
    s.add_argument("--json", action="store_true", help="print JSON instead of a summary")


def _twin_tags(args: argparse.Namespace) -> dict[str, str]:
    return {"source": "twin", "scenario": args.scenario, "seed": str(args.seed),
            "truth": Path(args.truth).name if args.truth else "twin_truth"}



def _cmd_simulate_probe(args: argparse.Namespace) -> int:
    from ..io import measurement_tags, write_probe_csv
    from ..protocols import DEFAULT_MARKER_MM, probe_protocol
    from ..twin import run_probe_protocol, true_marker_mm
    nominal = tuple(args.marker_mm) if args.marker_mm else DEFAULT_MARKER_MM
    robot = simulation_robot(args, "probe")
    protocol = probe_protocol(geometry=robot.geometry.probe, marker_mm=nominal)
    data = run_probe_protocol(robot, protocol, marker_mm=true_marker_mm(args.seed, nominal))
    tags = measurement_tags("probe", protocol="grid", **_twin_tags(args),
                            **{k: repr(float(v)) for k, v in zip(_MARKER_TAGS, nominal)})
    write_probe_csv(args.out, data, tags=tags)
    print(f"wrote {len(data)} rows to {args.out} (scenario {args.scenario}, seed {args.seed})",
          file=sys.stderr)
    return EXIT_OK


def _cmd_simulate_needle(args: argparse.Namespace) -> int:
    from ..io import measurement_tags, write_needle_csv
    from ..protocols import needle_protocol
    from ..twin import run_needle_protocol
    robot = simulation_robot(args, "needle")
    loaded = load_params(args.params, geometry(args))
    calibration_used(loaded, _POSITIONER_PARTS, "simulate needle")
    data = run_needle_protocol(robot, needle_protocol(geometry=robot.geometry), loaded.calibration)
    write_needle_csv(args.out, data, tags=measurement_tags("needle", protocol="poses_depths_rotations",
                                                           **_twin_tags(args)))
    print(f"trusbot: the twin's controller planned with {loaded.source.describe()}", file=sys.stderr)
    print(f"wrote {len(data)} rows to {args.out} (scenario {args.scenario}, seed {args.seed})",
          file=sys.stderr)
    return EXIT_OK


def _marker_from(args: argparse.Namespace, tags: dict) -> tuple[tuple[float, float, float], str]:
    """The nominal marker position and where it came from (option, file tags, default)."""
    from ..errors import DataFileError
    from ..protocols import DEFAULT_MARKER_MM
    if args.marker_mm:
        return tuple(args.marker_mm), "--marker-mm"
    if any(k in tags for k in _MARKER_TAGS):
        try:
            values = tuple(float(tags[k]) for k in _MARKER_TAGS)
        except (KeyError, ValueError):
            raise DataFileError(args.csv, "the tag line's marker_x_mm, marker_y_mm, marker_z_mm must all "
                                "be numbers (mm)", line=1, column="marker_mm") from None
        return values, "the file's tags"  # type: ignore[return-value]
    return DEFAULT_MARKER_MM, "default"


def _options(args: argparse.Namespace):
    from ..calibration import CalibrationOptions
    return CalibrationOptions(robust=args.robust)


def _cmd_calibrate_probe(args: argparse.Namespace) -> int:
    from ..calibration.serial import calibrate_probe
    from ..io import read_probe_csv
    robot = geometry(args)
    data = read_probe_csv(args.csv, geometry=robot)
    loaded = load_params(args.params, robot, args)
    marker, marker_source = _marker_from(args, data.tags)
    result = calibrate_probe(data, args.method, geometry=robot, marker_mm=marker, options=_options(args))
    inputs = {"csv": args.csv, "file_tags": data.tags, "marker_nominal_mm": list(marker),
              "marker_nominal_from": marker_source}
    return _report(args, result, loaded, [], inputs)


def _cmd_calibrate_needle(args: argparse.Namespace) -> int:
    from ..calibration.serial import calibrate_needle
    from ..io import read_needle_csv
    robot = geometry(args)
    loaded = load_params(args.params, robot, args)
    # a robot built to its tolerances is far off the design: its tips are judged against --params
    data = read_needle_csv(args.csv, geometry=robot, calibration=loaded.calibration if args.params else None)
    if not data.has_guide and not args.params:
        raise TrusbotError("calibrate needle needs --params CAL with the positioner's errors (stages "
                           "and assembly, from 'calibrate stage' and 'calibrate assembly'): they give "
                           "T1 and T2 for a file without the measured guide line (ins_x_mm ... guide_z_mm "
                           "columns, which 'simulate needle' writes)")
    result = calibrate_needle(data, loaded.calibration, args.method, geometry=robot, options=_options(args))
    if result.reference == "guide":
        reference = f"measured guide line ({result.guide_poses} poses: T2 and the guide point, needle retracted)"
    else:
        reference = f"positioner model from {loaded.source.describe()}"
    inputs = {"csv": args.csv, "file_tags": data.tags, "reference": reference}
    return _report(args, result, loaded, [] if result.reference == "guide" else _POSITIONER_PARTS, inputs)


def _report(args: argparse.Namespace, result, loaded, needed: list[str], inputs: dict) -> int:
    from ..calibration import with_result
    from ..io import write_calibration
    used = calibration_used(loaded, needed, f"calibrate {result.part}")
    if args.out:
        robot = geometry(args)
        write_calibration(args.out, with_result(loaded.calibration, result.part, result), robot,
                          provenance=provenance(args, robot, [args.csv], loaded))
    doc = result.to_dict()
    doc["inputs"] = inputs
    doc["calibration"] = used
    if args.json:
        print_json(doc)
        return EXIT_OK
    kind = type(result.parameters)
    units = dict(zip(kind.NAMES, kind.UNITS))
    print(f"calibration: {loaded.source.describe()}")
    if "reference" in inputs:
        print(f"reference of the fit: {inputs['reference']}")
    print(f"{result.part}, method {result.method}: average error {result.initial_error_mm:.4f} mm -> "
          f"{result.average_error_mm:.4f} mm in {result.seconds:.3f} s ({result.nfev} evaluations)")
    held = {h["parameter"]: h for h in result.held}
    for n, value in doc["parameters"].items():
        unit = units[n]
        if n in held and result.method == "lm":
            extra = "  (not identifiable: held at 0)"
        elif n in held:
            extra = (f" ± {held[n]['posterior_sd']:.4g} {unit}  (not identifiable: the prior; "
                     f"posterior sd / prior sd = {held[n]['posterior_over_prior_sd']:.6f})")
        else:
            extra = f" ± {result.std[n]:.4g} {unit}" if result.std and n in result.std else ""
            if result.pose_jackknife_std is not None:
                extra += f"  (leave-one-pose-out ± {result.pose_jackknife_std[n]:.4g})"
        print(f"  {n:10s}{value:12.6f} {unit}{extra}")
    for n, value in result.nuisance.items():
        sd = f" ± {result.nuisance_std[n]:.4g} mm" if result.nuisance_std and n in result.nuisance_std else ""
        print(f"  {n:12s}{value:10.4f} mm{sd}  (marker in the probe frame, fitted)")
    if result.observability is not None:
        print(result.observability.describe(
            f"the identifiable parameters ({', '.join(result.identifiability.identifiable)})"))
    for w in result.warnings:
        print(f"warning: {w}", file=sys.stderr)
    if args.out:
        print(f"wrote {args.out}")
    return EXIT_OK
