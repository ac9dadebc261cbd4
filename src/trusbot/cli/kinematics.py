"""``fk``, ``ik``, ``plan``, ``workspace``: the robot's geometry, no measurements."""

from __future__ import annotations

import argparse
import math
import sys

from ..errors import TrusbotError
from ..io.table import Column
from ..params import STAGE_NAMES
from ._common import (EXIT_OK, EXIT_UNREACHABLE, add_command, calibration_used, coordinate,
                      geometry, load_params, number, print_json, stage_of)
from ._files import figure_suffixes, input_file, output_file
from ._parser import hidden_alias


def _image_suffixes():
    from ..viz.output import IMAGE_SUFFIXES
    return IMAGE_SUFFIXES


def _rows_option(s: argparse.ArgumentParser, help: str) -> None:
    """The rows a stage command reads: ``CSV`` by its place (``--in CSV``, the old name, hidden)."""
    rows = input_file(s, "csv", metavar="CSV", help=help)
    hidden_alias(s, "--in", of=rows)
    s.add_argument("--stage", choices=STAGE_NAMES,
                   help="which five-bar stage (default: the file's stage= tag)")
    input_file(s, "--params", metavar="CAL", help="calibration file (default: nominal model)")


def register(commands: argparse._SubParsersAction) -> None:
    s = add_command(commands, "fk", _cmd_fk,
                    help="stage forward kinematics: CSV with x_mm,y_mm,status added; exit 3 if a "
                    "row is outside the joint limits")
    _rows_option(s, "rows with theta1_rad,theta2_rad (rad); other columns are kept")

    s = add_command(commands, "ik", _cmd_ik,
                    help="stage inverse kinematics: CSV with theta1_rad,theta2_rad,status")
    _rows_option(s, "rows with x_mm,y_mm (mm, stage frame); other columns are kept")
    s.add_argument("--branch", choices=("auto", "negative", "positive"), default="auto",
                   help="solution inside the two-solution disc (default auto: ρ < 0)")

    s = add_command(commands, "plan", _cmd_plan, help="plan all 8 joints for a target")
    s.add_argument("--target", nargs=3, type=coordinate, metavar=("X", "Y", "Z"),
                   help="target in the base frame (mm)")
    s.add_argument("--sagittal", nargs=2, type=coordinate, metavar=("U", "V"),
                   help="target in the sagittal image (mm) instead of --target")
    s.add_argument("--transverse", nargs=2, type=coordinate, metavar=("A", "B"),
                   help="target in the transverse image (mm) instead of --target")
    s.add_argument("--probe-rotation-deg", type=number(-360, 360, unit="deg"), default=0.0,
                   help="probe rotation when the image was taken (deg, default 0)")
    s.add_argument("--probe-translation-mm", type=coordinate, default=0.0,
                   help="probe translation when the image was taken (mm, default 0)")
    s.add_argument("--entry", nargs=3, type=coordinate, metavar=("X", "Y", "Z"),
                   help="a point the needle must pass through, base frame (mm; not with --direction)")
    s.add_argument("--direction", nargs=3, type=number(-1e3, 1e3), metavar=("UX", "UY", "UZ"),
                   help="needle direction into the patient, base frame (unit vector; default -z)")
    s.add_argument("--image", nargs=3, type=coordinate, metavar=("X", "Y", "Z"),
                   help="target in the 3-D image frame (mm), mapped by --registration")
    input_file(s, "--registration", metavar="REG.json",
               help="image-to-base registration (from 'trusbot register'): needed by --image; "
                    "its TRE enters the tip error")
    input_file(s, "--params", metavar="CAL", help="calibration file (default: nominal model); "
               "its covariance (calibrate --method map) gives the tip error")
    s.add_argument("--json", action="store_true", help="print JSON instead of a table")
    output_file(s, "--figure", metavar="PNG", suffixes=_image_suffixes,
                help="also draw the planned pose in 3D (target, path, insertion cone) into this "
                   "image (.png, .svg, .pdf)")

    s = add_command(commands, "workspace", _cmd_workspace,
                    help="the paper's workspace requirements, computed")
    s.add_argument("--json", action="store_true", help="print JSON instead of a table")
    output_file(s, "--figure", metavar="PNG", suffixes=figure_suffixes,
                help="also draw the workspace into this image")


def _cmd_fk(args: argparse.Namespace) -> int:
    import numpy as np

    from ..errors import DataFileError
    from ..io import format_table, read_table
    from ..io.measurement_checks import check_angles, delta_in_degrees
    from ..kinematics import stage_fk_checked
    from ..kinematics.compliance import compliance_of, stage_deflection
    args.stage = stage_of(args, args.csv)
    table = read_table(args.csv, ("theta1_rad", "theta2_rad"), what="joint rows",
                       max_angle_rad=None)
    for name in ("x_mm", "y_mm", "status"):
        if name in table.header:
            raise TrusbotError(f"{args.csv}: already has a column '{name}'; fk adds it, "
                               "so rename or remove it first")
    robot = geometry(args)
    stage_geometry = robot.stage(args.stage)
    loaded = load_params(args.params, robot, args)
    part = f"stages.{args.stage}"
    calibration_used(loaded, [part], "fk")
    q = np.column_stack([table.numbers["theta1_rad"], table.numbers["theta2_rad"]])
    degrees = delta_in_degrees(q[:, 1] - q[:, 0], stage_geometry.delta_limits_rad)
    if np.any(degrees):
        k = int(np.argmax(degrees))
        raise DataFileError(args.csv, f"Δ = theta2_rad − theta1_rad = {q[k, 1] - q[k, 0]:g} looks like "
                            "degrees (inside the Δ limits read as degrees, not in radians); columns "
                            "ending in _rad take radians", line=table.lines[k], column="theta2_rad")
    check_angles(table.numbers, ("theta1_rad", "theta2_rad"), source=args.csv, lines=table.lines)
    errors = loaded.calibration.stage(args.stage)
    result = stage_fk_checked(q, stage_geometry, errors, strict=False)
    # a calibration with the load's compliance: where the loaded stage end is
    points = result.points + stage_deflection(q, stage_geometry, errors,
                                              compliance_of(loaded.calibration, args.stage))
    cols: dict[str, Column] = dict(table.text)
    cols["x_mm"], cols["y_mm"] = points[:, 0], points[:, 1]
    cols["status"] = list(result.status)
    sys.stdout.write(format_table(cols))
    print(f"trusbot: fk {args.stage} stage, calibration: {loaded.source.describe()}", file=sys.stderr)
    bad = int(np.count_nonzero(~result.ok))
    if bad:
        lo, hi = (math.degrees(v) for v in stage_geometry.delta_limits_rad)
        print(f"trusbot: {bad} of {len(q)} rows are outside the joint limits (Δ = θ2 − θ1 in "
              f"[{lo:g}°, {hi:g}°], short of the singular Δ): no point for them (status column)",
              file=sys.stderr)
        return EXIT_UNREACHABLE
    return EXIT_OK


def _cmd_ik(args: argparse.Namespace) -> int:
    import numpy as np

    from ..io import format_table, read_table
    from ..kinematics.compliance import compliance_of, deflected_stage_ik
    args.stage = stage_of(args, args.csv)
    table = read_table(args.csv, ("x_mm", "y_mm"), what="target rows")
    for name in ("theta1_rad", "theta2_rad", "status"):
        if name in table.header:
            raise TrusbotError(f"{args.csv}: already has a column '{name}'; ik adds it, "
                               "so rename or remove it first")
    robot = geometry(args)
    stage_geometry = robot.stage(args.stage)
    loaded = load_params(args.params, robot, args)
    calibration_used(loaded, [f"stages.{args.stage}"], "ik")
    errors = loaded.calibration.stage(args.stage)
    p = np.column_stack([table.numbers["x_mm"], table.numbers["y_mm"]])
    sol = deflected_stage_ik(p, stage_geometry, errors, compliance_of(loaded.calibration, args.stage),
                             branch=args.branch, strict=False, stage_name=args.stage)
    cols: dict[str, Column] = dict(table.text)
    cols["theta1_rad"], cols["theta2_rad"] = sol.joints[:, 0], sol.joints[:, 1]
    cols["status"] = ["ok" if ok else "unreachable" for ok in sol.reachable]
    sys.stdout.write(format_table(cols))
    print(f"trusbot: ik {args.stage} stage, calibration: {loaded.source.describe()}", file=sys.stderr)
    bad = int(np.count_nonzero(~sol.reachable))
    if bad:
        print(f"trusbot: {bad} of {len(p)} targets are unreachable (status column)",
              file=sys.stderr)
        return EXIT_UNREACHABLE
    return EXIT_OK


def _cmd_plan(args: argparse.Namespace) -> int:
    from ..twin.robot import DriveConfig
    from ..uncertainty.plan_request import calibration_parts, plan_document, plan_request

    robot = geometry(args)
    loaded = load_params(args.params, robot, args)
    in_plane = args.sagittal is not None or args.transverse is not None
    used = calibration_used(loaded, calibration_parts(in_image_plane=in_plane), "plan")
    _check_one_target(args)
    planned = plan_request(
        target_mm=args.target, image_mm=args.image, sagittal_mm=args.sagittal, transverse_mm=args.transverse,
        probe_rotation_rad=math.radians(args.probe_rotation_deg), probe_translation_mm=float(args.probe_translation_mm),
        registration=_registration(args.registration), geometry=robot, calibration=loaded.calibration,
        joint_resolution=DriveConfig().resolution(), entry=args.entry, direction=args.direction)
    if args.figure is not None:
        from ..viz import PlannedInsertion, insertion_figure, save_figure
        save_figure(insertion_figure(PlannedInsertion.from_plan(planned.plan), robot,
                                     loaded.calibration if args.params else None), args.figure)
    doc = plan_document(planned, calibration=used)
    if args.json:
        print_json(doc)
    else:
        _print_plan(doc, planned, robot, loaded.source.describe())
    return EXIT_OK


def _check_one_target(args: argparse.Namespace) -> None:
    """Refuse, naming the flags, anything but one target (``--image`` with its registration)."""
    if sum(x is not None for x in (args.target, args.sagittal, args.transverse, args.image)) != 1:
        raise TrusbotError("plan needs exactly one of --target X Y Z, --sagittal U V, "
                           "--transverse A B, --image X Y Z")
    if args.image is not None and args.registration is None:
        raise TrusbotError("--image needs --registration REG.json (from 'trusbot register')")


def _registration(path: str | None):
    """The registration file at ``path`` (``trusbot register``), or None."""
    if path is None:
        return None
    from ..calibration.registration_file import read_registration
    return read_registration(path)


def _print_plan(doc: dict, planned, robot, calibration: str) -> None:
    """The plan as a table on stdout: target, insertion point, joints, tip error and its sources."""
    print(f"target            {_xyz(doc['target_mm'])} mm")
    print(f"insertion point   {_xyz(doc['insertion_point_mm'])} mm "
          f"(z = {robot.insertion_plane_z_mm:g})")
    print(f"tilt              {doc['tilt_deg']:.3f} deg   depth {doc['depth_mm']:.3f} mm")
    print(f"calibration       {calibration}")
    for note in planned.plan.notes:
        print(f"note              {note}")
    for name, value in doc["joints"].items():
        # the name without its unit suffix: the unit printed is the value's
        if name.endswith("_rad"):
            shown = f"{name.removesuffix('_rad'):20s}{math.degrees(value):10.4f} deg"
        else:
            shown = f"{name.removesuffix('_mm'):20s}{value:10.4f} mm"
        print(f"  {shown}")
    parts = ", ".join(f"{k} {v:.3f}" for k, v in doc["contributions_mm"].items())
    pct = f"{100 * doc['confidence']:g} %"
    print(f"tip error ({pct})  {doc['tip_error_mm']:.3f} mm (largest semi-axis of the {pct} "
          f"ellipsoid; {parts} mm alone)")
    print("  includes: " + ", ".join(f"{k} ({v})" for k, v in doc["sources"].items()))
    if planned.reason is not None:
        print(f"  why: {planned.reason}")
    for note in doc["assumptions"]:
        print(f"  assumed: {note}")


def _xyz(p) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in p) + ")"


def _cmd_workspace(args: argparse.Namespace) -> int:
    from ..workspace import analyse_workspace
    report = analyse_workspace(geometry(args))
    if args.figure:
        from ..report.figures import workspace_figure
        workspace_figure(report, args.figure)
    if args.json:
        print_json(report.to_dict())
    else:
        for r in report.requirements:
            shown = ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else
                              f"{k} none" if v is None else f"{k} {v}"
                              for k, v in r.items() if k not in ("name", "met"))
            print(f"{r['name']:18s} {'met' if r['met'] else 'NOT MET':8s} {shown}")
        if args.figure:
            print(f"figure: {args.figure}")
    return EXIT_OK
