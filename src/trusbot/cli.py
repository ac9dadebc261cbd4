"""The ``trusbot`` command line (DESIGN.md §8).

Each command parses its arguments and calls one library function. Exit codes:
0 ok, 2 bad input, 3 unreachable, 1 internal error; user mistakes never print a
traceback (set ``TRUSBOT_DEBUG=1`` to see one for internal errors).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .errors import TrusbotError, UnreachableError
from .params import STAGE_NAMES, Calibration, RobotGeometry

__all__ = ["main", "EXIT_OK", "EXIT_INTERNAL", "EXIT_BAD_INPUT", "EXIT_UNREACHABLE"]

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT, EXIT_UNREACHABLE = 0, 1, 2, 3

_COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {}


def command(name: str):
    def register(fn):
        _COMMANDS[name] = fn
        return fn
    return register


def _geometry(args) -> RobotGeometry:
    return RobotGeometry.from_toml(args.config) if args.config else RobotGeometry()


def _calibration(path: str | None) -> Calibration:
    if path is None:
        return Calibration()
    from .io import read_calibration
    return read_calibration(path)


def _print_json(obj) -> None:
    from .io.json_values import json_default
    print(json.dumps(obj, indent=2, default=json_default))


# --------------------------------------------------------------------------- kinematics
@command("fk")
def _cmd_fk(args) -> int:
    from .io import format_table, read_table
    from .kinematics import stage_fk
    table = read_table(args.input, ("theta1_rad", "theta2_rad"), what="joint rows")
    for name in ("x_mm", "y_mm"):
        if name in table.header:
            raise TrusbotError(f"{args.input}: already has a column '{name}'; fk adds it, "
                               "so rename or remove it first")
    geometry = _geometry(args).stage(args.stage)
    errors = _calibration(args.params).stage(args.stage)
    q = np.column_stack([table.numbers["theta1_rad"], table.numbers["theta2_rad"]])
    xy = stage_fk(q, geometry, errors)
    cols = dict(table.text)
    cols["x_mm"], cols["y_mm"] = xy[:, 0], xy[:, 1]
    sys.stdout.write(format_table(cols))
    return EXIT_OK


@command("ik")
def _cmd_ik(args) -> int:
    from .io import format_table, read_table
    from .kinematics import stage_ik
    table = read_table(args.input, ("x_mm", "y_mm"), what="target rows")
    for name in ("theta1_rad", "theta2_rad", "status"):
        if name in table.header:
            raise TrusbotError(f"{args.input}: already has a column '{name}'; ik adds it, "
                               "so rename or remove it first")
    geometry = _geometry(args).stage(args.stage)
    errors = _calibration(args.params).stage(args.stage)
    p = np.column_stack([table.numbers["x_mm"], table.numbers["y_mm"]])
    sol = stage_ik(p, geometry, errors, branch=args.branch, strict=False, stage_name=args.stage)
    cols = dict(table.text)
    cols["theta1_rad"], cols["theta2_rad"] = sol.joints[:, 0], sol.joints[:, 1]
    cols["status"] = ["ok" if ok else "unreachable" for ok in sol.reachable]
    sys.stdout.write(format_table(cols))
    bad = int(np.count_nonzero(~sol.reachable))
    if bad:
        print(f"trusbot: {bad} of {len(p)} targets are unreachable (status column)", file=sys.stderr)
        return EXIT_UNREACHABLE
    return EXIT_OK


@command("plan")
def _cmd_plan(args) -> int:
    from .planning import plan, plan_from_image
    geometry = _geometry(args)
    kwargs = dict(entry=args.entry, geometry=geometry, calibration=_calibration(args.params))
    if args.direction is not None:
        kwargs["direction"] = args.direction
    if sum(x is not None for x in (args.target, args.sagittal, args.transverse)) != 1:
        raise TrusbotError("plan needs exactly one of --target X Y Z, --sagittal U V, --transverse A B")
    if args.target is not None:
        result = plan(args.target, **kwargs)
    else:
        plane, point = ("sagittal", args.sagittal) if args.sagittal else ("transverse", args.transverse)
        result = plan_from_image(point, plane, math.radians(args.probe_rotation_deg),
                                 args.probe_translation_mm, **kwargs)
    doc = result.to_dict()
    if args.json:
        _print_json(doc)
    else:
        print(f"target            {_xyz(doc['target_mm'])} mm")
        print(f"insertion point   {_xyz(doc['insertion_point_mm'])} mm (z = {geometry.insertion_plane_z_mm:g})")
        print(f"tilt              {doc['tilt_deg']:.3f} deg   depth {doc['depth_mm']:.3f} mm")
        for name, value in doc["joints"].items():
            shown = f"{math.degrees(value):10.4f} deg" if name.endswith("_rad") else f"{value:10.4f} mm"
            print(f"  {name:22s}{shown}")
    return EXIT_OK


def _xyz(p) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in p) + ")"


@command("workspace")
def _cmd_workspace(args) -> int:
    from .workspace import analyse_workspace
    report = analyse_workspace(_geometry(args))
    if args.figure:
        from .report.figures import workspace_figure
        workspace_figure(report, args.figure)
    if args.json:
        _print_json(report.to_dict())
    else:
        for r in report.requirements:
            shown = ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}"
                              for k, v in r.items() if k not in ("name", "met"))
            print(f"{r['name']:18s} {'met' if r['met'] else 'NOT MET':8s} {shown}")
        if args.figure:
            print(f"figure: {args.figure}")
    return EXIT_OK


# --------------------------------------------------------------------------- twin
def _robot(args, seed_offset: int = 0):
    from .twin import OpticalTracker, VirtualRobot
    truth = _calibration(args.truth) if args.truth else None
    if args.noise_mm is not None and not (math.isfinite(args.noise_mm) and args.noise_mm >= 0):
        raise TrusbotError(f"--noise-mm {args.noise_mm} must be a finite number >= 0")
    tracker = OpticalTracker(sigma_mm=0.015 if args.noise_mm is None else args.noise_mm,
                             rng=np.random.default_rng([args.seed, 1, seed_offset]))
    return VirtualRobot(_geometry(args), truth=truth, scenario=args.scenario, tracker=tracker,
                        seed=args.seed + 7919 * seed_offset)


@command("simulate")
def _cmd_simulate(args) -> int:
    from .io import write_assembly_csv, write_stage_csv
    from .twin import (assembly_protocol, read_stage_protocol, run_assembly_protocol,
                       run_stage_protocol, single_stage_protocol, verification_protocol)
    if args.kind == "stage":
        robot = _robot(args, seed_offset=0 if args.stage == "top" else 1)
        protocol = read_stage_protocol(args.poses) if args.poses else single_stage_protocol()
        data = run_stage_protocol(robot, args.stage, protocol)
        write_stage_csv(args.out, data)
    else:
        robot = _robot(args, seed_offset=2 if args.protocol == "calibration" else 3)
        protocol = assembly_protocol() if args.protocol == "calibration" else verification_protocol()
        data = run_assembly_protocol(robot, protocol, _calibration(args.params))
        write_assembly_csv(args.out, data)
    print(f"wrote {len(data)} rows to {args.out} (scenario {args.scenario}, seed {args.seed})",
          file=sys.stderr)
    return EXIT_OK


@command("design-poses")
def _cmd_design_poses(args) -> int:
    from .calibration.design import design_poses, evaluate_poses
    from .io import format_table, write_table
    from .twin import read_stage_protocol, stage_protocol_columns
    geometry = _geometry(args).stage(args.stage)
    for flag, value, low in (("--sigma-mm", args.sigma_mm, 1e-300), ("--joint-sigma-rad", args.joint_sigma_rad, 0.0)):
        if not (math.isfinite(value) and value >= low):
            raise TrusbotError(f"{flag} {value} must be {'> 0' if low else '>= 0'}")
    if not (math.isfinite(args.approach_deg) and 0 <= args.approach_deg <= 10):
        raise TrusbotError(f"--approach-deg {args.approach_deg} must lie in [0, 10]")
    cols = None
    if args.evaluate:
        joints = read_stage_protocol(args.evaluate).commanded_joints(geometry, stage_name=args.stage)
        label = f"poses of {args.evaluate}"
    else:
        if args.n is None or args.n < 1:
            raise TrusbotError("design-poses needs --n N >= 1 (or --evaluate CSV)")
        design = design_poses(args.n, geometry, criterion=args.criterion, sigma_mm=args.sigma_mm,
                              joint_sigma_rad=args.joint_sigma_rad)
        joints = design.joints
        label = f"{args.n} {args.criterion}-optimal poses"
        cols = stage_protocol_columns(joints, design.points, math.radians(args.approach_deg))
        if args.out:
            write_table(args.out, cols)
    doc = evaluate_poses(joints, geometry, criterion=args.criterion, sigma_mm=args.sigma_mm,
                         joint_sigma_rad=args.joint_sigma_rad)
    obs = doc["observability"]
    if args.json:
        _print_json({**doc, "observability": obs.to_dict()})
        return EXIT_OK
    if cols is not None and not args.out:
        sys.stdout.write(format_table(cols))
    print(f"{label}: {args.criterion}-criterion {doc['value']:.4g} (288-pose radial protocol: "
          f"{doc['protocol_288_value']:.4g}); condition number {obs.condition_number:.3g}, O1 {obs.o1:.3g}",
          file=sys.stderr)
    if obs.warning():
        print(f"warning: {obs.warning()}", file=sys.stderr)
    if args.out:
        print(f"wrote {args.out}", file=sys.stderr)
    return EXIT_OK


# --------------------------------------------------------------------------- calibration
class _Progress:
    """A tqdm bar on stderr for a terminal, nothing otherwise (and never with --json)."""

    def __init__(self, enabled: bool, desc: str) -> None:
        self.bar = None
        if enabled and sys.stderr.isatty():
            from tqdm import tqdm
            self.bar = tqdm(desc=desc, unit="it", file=sys.stderr, leave=False)

    def __call__(self) -> None:
        if self.bar is not None:
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


@command("informative")
def _cmd_informative(args) -> int:
    from .calibration import informative_values
    iv = informative_values(_geometry(args).top)
    if args.figure:
        from .report.figures import informative_figure
        informative_figure(iv, args.figure)
    doc = iv.to_dict()
    if args.json:
        _print_json(doc)
    else:
        print(f"{'parameter':10s}{'max informative':>16s}{'paper Table 1':>15s}{'× tolerance':>13s}{'collinearity':>14s}")
        for name in iv.names:
            print(f"{name:10s}{iv.maximum[name]:16.3f}{doc['paper_table1'][name]:15.1f}"
                  f"{iv.tolerance_scaled[name]:13.3f}{iv.collinearity[name]:14.1f}")
        print("groups (InfoPSO order): " + "  ".join("{" + ", ".join(g) + "}" for g in iv.groups))
    return EXIT_OK


def _report_calibration(args, result, calibration) -> int:
    from .io import write_calibration
    if args.out:
        write_calibration(args.out, calibration)
    doc = result.to_dict()
    if args.json:
        _print_json(doc)
        return EXIT_OK
    names = list(doc["parameters"])
    print(f"method {result.method}: average error {result.initial_error_mm:.4f} -> "
          f"{result.average_error_mm:.4f} mm in {result.seconds:.3f} s ({result.nfev} evaluations)")
    for n in names:
        sd = f"  ± {doc['std'][n]:.4g}" if "std" in doc else ""
        print(f"  {n:8s}{doc['parameters'][n]:12.5f}{sd}")
    obs = result.observability
    if obs is not None:
        sv = ", ".join(f"{v:.3g}" for v in obs.singular_values)
        print(f"observability of these poses (tolerance-scaled Jacobian): singular values [{sv}], "
              f"condition number {obs.condition_number:.3g} (unscaled {obs.condition_number_unscaled:.3g}), "
              f"O1 {obs.o1:.3g}")
    for w in result.warnings:
        print(f"warning: {w}", file=sys.stderr)
    if args.out:
        print(f"wrote {args.out}")
    return EXIT_OK


def _cal_options(args):
    from .calibration import CalibrationOptions
    return CalibrationOptions(robust=getattr(args, "robust", False))


@command("calibrate")
def _cmd_calibrate(args) -> int:
    from .calibration import calibrate_assembly, calibrate_stage, with_result
    from .io import read_assembly_csv, read_stage_csv
    geometry = _geometry(args)
    progress = _Progress(not args.json and args.method in ("pso", "infopso"), f"{args.method}")
    try:
        if args.kind == "stage":
            data = read_stage_csv(args.csv)
            base = _calibration(args.params)
            result = calibrate_stage(data, args.method, geometry=geometry.stage(args.stage),
                                     seed=args.seed, options=_cal_options(args), progress=progress)
            calibration = with_result(base, args.stage, result)
        else:
            if not args.params:
                raise TrusbotError("calibrate assembly needs --params CAL with the two stages' errors "
                                   "(from 'calibrate stage')")
            stages = _calibration(args.params)
            data = read_assembly_csv(args.csv)
            result = calibrate_assembly(data, stages, args.method, geometry=geometry, seed=args.seed,
                                        options=_cal_options(args), progress=progress)
            calibration = with_result(stages, "assembly", result)
    finally:
        progress.close()
    return _report_calibration(args, result, calibration)


@command("verify")
def _cmd_verify(args) -> int:
    from .calibration import verify
    from .io import read_assembly_csv
    data = read_assembly_csv(args.csv)
    if not args.params:
        raise TrusbotError("verify needs --params CAL (the calibration to verify)")
    result = verify(data, _calibration(args.params), _geometry(args))
    if args.figure:
        from .report.figures import verification_figure
        verification_figure(result, args.figure)
    doc = result.to_dict()
    if args.json:
        _print_json(doc)
    else:
        print(f"{'z (mm)':>8s}{'original (mm)':>15s}{'modified (mm)':>15s}{'reduction':>11s}")
        for z, a, b, c in zip(doc["z_mm"], doc["original_error_mm"], doc["modified_error_mm"],
                              doc["reduction"]):
            print(f"{z:8.1f}{a:15.4f}{b:15.4f}{100 * c:10.1f}%")
    return EXIT_OK


# --------------------------------------------------------------------------- slicer
@command("serve")
def _cmd_serve(args) -> int:
    import logging
    try:
        from .igtl import BRPController, BRPServer
    except ImportError as exc:
        raise TrusbotError(f"trusbot serve needs the slicer extra ({exc.name} is missing): "
                           "pip install 'trusbot[slicer]'") from None
    from .twin import VirtualRobot
    if args.heartbeat_s is not None and not args.heartbeat_s > 0:
        raise TrusbotError(f"--heartbeat-s {args.heartbeat_s} must be > 0")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(message)s",
                        stream=sys.stderr)
    geometry = _geometry(args)
    robot = VirtualRobot(geometry, scenario=args.scenario, seed=args.seed)
    controller = BRPController(robot, geometry, _calibration(args.params), speed=args.speed)
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"trusbot: warning: listening on {args.host}, not only on this machine", file=sys.stderr)
    try:
        server = BRPServer(controller, args.host, args.port, heartbeat_s=args.heartbeat_s).start()
    except OSError as exc:
        raise TrusbotError(f"cannot listen on {args.host}:{args.port}: {exc.strerror or exc}") from None
    print(f"trusbot serve: BRP robot (twin, scenario {args.scenario}) on {args.host}:{server.port}; "
          "Ctrl-C to stop", file=sys.stderr)
    import signal
    signal.signal(signal.SIGTERM, lambda *_: server.request_stop())
    server.serve_forever()
    return EXIT_OK


# --------------------------------------------------------------------------- demo
@command("demo")
def _cmd_demo(args) -> int:
    import time
    from .report.demo import DEMO_STEPS, run_demo
    t0 = time.perf_counter()
    bar = None
    if sys.stderr.isatty():
        from tqdm import tqdm
        bar = tqdm(total=len(DEMO_STEPS), desc="demo", file=sys.stderr, leave=False)
    state = {"n": 0}

    def step(name):
        if bar is not None:
            bar.set_description(name)
            if state["n"]:
                bar.update(1)
        else:
            print(f"[{state['n'] + 1}/{len(DEMO_STEPS)}] {name}", file=sys.stderr)
        state["n"] += 1
    try:
        r = run_demo(args.out, seed=args.seed, scenario=args.scenario, quick=args.quick,
                     geometry=_geometry(args), step=step)
    finally:
        if bar is not None:
            bar.close()
    t2 = r["tables_2_3"]
    v = r["verification"]["ours"]["infopso"]
    print(f"\ntrusbot demo: scenario {args.scenario}, seed {args.seed}, {time.perf_counter() - t0:.1f} s")
    print(f"{'':34s}{'ours':>18s}{'paper':>18s}")
    for stage, paper in (("top", "2.778 -> 1.499"), ("bottom", "1.543 -> 0.975")):
        o = t2[stage]["ours"]["infopso"]
        print(f"{stage + ' stage error (InfoPSO)':34s}{o['initial_error_mm']:8.3f} -> {o['average_error_mm']:5.3f}"
              f"{paper:>18s}")
    for stage in ("top", "bottom"):
        flags = " ".join(f"{m}:{'ok' if row['physical'] else 'UNPHYSICAL'}" for m, row in t2[stage]["ours"].items())
        print(f"{stage + ' stage lengths':34s}{flags}")
    for i, paper in enumerate(("1.497 -> 0.963", "2.654 -> 1.846")):
        print(f"{'verification z = %.0f mm' % v['z_mm'][i]:34s}{v['original_error_mm'][i]:8.3f} -> "
              f"{v['modified_error_mm'][i]:5.3f}{paper:>18s}")
    ins = r["insertion"]["runs"]["calibrated"]
    print(f"{'planned insertion tip error':34s}{ins['tip_error_mm']:14.3f} mm")
    print(f"\nreport: {Path(args.out) / 'report.html'}")
    return EXIT_OK


# --------------------------------------------------------------------------- parser
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="trusbot", description=__doc__.splitlines()[0])
    p.add_argument("--config", metavar="GEOMETRY.toml", help="robot geometry (default: the design)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("fk", help="stage forward kinematics: CSV with x_mm,y_mm added")
    s.add_argument("--stage", choices=STAGE_NAMES, required=True)
    s.add_argument("--in", dest="input", required=True, metavar="CSV")
    s.add_argument("--params", metavar="CAL", help="calibration file (default: nominal model)")

    s = sub.add_parser("ik", help="stage inverse kinematics: CSV with theta1_rad,theta2_rad,status")
    s.add_argument("--stage", choices=STAGE_NAMES, required=True)
    s.add_argument("--in", dest="input", required=True, metavar="CSV")
    s.add_argument("--params", metavar="CAL")
    s.add_argument("--branch", choices=("auto", "negative", "positive"), default="auto",
                   help="solution inside the two-solution disc (default ρ < 0)")

    s = sub.add_parser("plan", help="plan all 8 joints for a target")
    s.add_argument("--target", nargs=3, type=float, metavar=("X", "Y", "Z"))
    s.add_argument("--sagittal", nargs=2, type=float, metavar=("U", "V"),
                   help="target in the sagittal image (mm) instead of --target")
    s.add_argument("--transverse", nargs=2, type=float, metavar=("A", "B"),
                   help="target in the transverse image (mm) instead of --target")
    s.add_argument("--probe-rotation-deg", type=float, default=0.0,
                   help="probe rotation when the image was taken")
    s.add_argument("--probe-translation-mm", type=float, default=0.0)
    s.add_argument("--entry", nargs=3, type=float, metavar=("X", "Y", "Z"))
    s.add_argument("--direction", nargs=3, type=float, metavar=("UX", "UY", "UZ"))
    s.add_argument("--params", metavar="CAL")
    s.add_argument("--json", action="store_true")

    s = sub.add_parser("workspace", help="the paper's workspace requirements, computed")
    s.add_argument("--json", action="store_true")
    s.add_argument("--figure", metavar="PNG")

    s = sub.add_parser("simulate", help="measurements from the digital twin")
    s.add_argument("kind", choices=("stage", "assembly"))
    s.add_argument("--out", required=True, metavar="CSV")
    s.add_argument("--stage", choices=STAGE_NAMES, default="top", help="for 'stage' (default top)")
    s.add_argument("--protocol", choices=("calibration", "verification"), default="calibration",
                   help="for 'assembly': the 141-pair grid or the 100 verification pairs")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--scenario", choices=("ideal", "paper"), default="paper")
    s.add_argument("--noise-mm", type=float, default=None, help="tracker σ per axis (default 0.015)")
    s.add_argument("--truth", metavar="CAL", help="true errors (default: the paper's Table 5)")
    s.add_argument("--params", metavar="CAL", help="model the twin's controller commands with")
    s.add_argument("--poses", metavar="CSV", help="for 'stage': run these poses (design-poses output, "
                   "or x_mm,y_mm targets) instead of the 288-pose protocol")

    s = sub.add_parser("design-poses", help="choose N calibration poses that determine the model best")
    s.add_argument("--stage", choices=STAGE_NAMES, required=True)
    s.add_argument("--n", type=int)
    s.add_argument("--criterion", choices=("I", "D", "A"), default="I",
                   help="I: best prediction over the workspace (default); D: log det; A: trace")
    s.add_argument("--sigma-mm", type=float, default=0.015,
                   help="expected residual per axis (tracker σ; larger for a stage with unmodeled errors)")
    s.add_argument("--joint-sigma-rad", type=float, default=0.0,
                   help="joint-angle noise (encoder, backlash) to design against (default 0)")
    s.add_argument("--approach-deg", type=float, default=2.0,
                   help="run each pose approached from this much lower on both discs (default 2°)")
    s.add_argument("--out", metavar="CSV")
    s.add_argument("--evaluate", metavar="CSV", help="report on an existing pose file instead")
    s.add_argument("--json", action="store_true")

    s = sub.add_parser("informative", help="informative values (Table 1) and the InfoPSO groups")
    s.add_argument("--json", action="store_true")
    s.add_argument("--figure", metavar="PNG")

    s = sub.add_parser("calibrate", help="identify stage errors or assembly offsets")
    s.add_argument("kind", choices=("stage", "assembly"))
    s.add_argument("csv", metavar="CSV")
    s.add_argument("--stage", choices=STAGE_NAMES, help="for 'stage'")
    s.add_argument("--method", choices=("infopso", "pso", "lm", "map"), default="infopso")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--params", metavar="CAL",
                   help="calibration to start from (stage: other stage kept; assembly: required)")
    s.add_argument("--robust", action="store_true", help="map: soft-l1 loss against outliers")
    s.add_argument("--out", metavar="CAL", help="write the calibration file")
    s.add_argument("--json", action="store_true")

    s = sub.add_parser("verify", help="original vs calibrated model at z = -140 and -200 mm")
    s.add_argument("csv", metavar="CSV", help="assembly-format measurements at new positions")
    s.add_argument("--params", metavar="CAL")
    s.add_argument("--json", action="store_true")
    s.add_argument("--figure", metavar="PNG", help="boxplots by radius (Fig. 19)")

    s = sub.add_parser("serve", help="OpenIGTLink robot server (BRP workphases) over the twin, for 3D Slicer")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=18944)
    s.add_argument("--params", metavar="CAL", help="calibration the robot plans with")
    s.add_argument("--scenario", choices=("ideal", "paper"), default="ideal")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--speed", type=float, default=10.0, help="simulated seconds per second (default 10)")
    s.add_argument("--heartbeat-s", type=float, default=None,
                   help="stop motion if the client is silent this long during a move")

    s = sub.add_parser("demo", help="the paper's whole experiment on the twin, with a report")
    s.add_argument("--out", default="trusbot-demo", metavar="DIR")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--scenario", choices=("paper", "ideal"), default="paper")
    s.add_argument("--quick", action="store_true", help="smaller swarms (for tests)")

    for extend in _EXTENSIONS:
        extend(sub)
    return p


#: Functions that add further sub-commands (registered by later modules).
_EXTENSIONS: list[Callable] = []


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit code."""
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: 0 for --help, 2 for usage errors
        return int(exc.code or 0)
    if args.command == "calibrate" and args.kind == "stage" and args.stage is None:
        print("trusbot: error: calibrate stage needs --stage top|bottom", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        return _COMMANDS[args.command](args)
    except UnreachableError as exc:
        print(f"trusbot: unreachable: {exc}", file=sys.stderr)
        return EXIT_UNREACHABLE
    except TrusbotError as exc:
        print(f"trusbot: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("trusbot: interrupted", file=sys.stderr)
        return EXIT_INTERNAL
    except BrokenPipeError:
        return EXIT_OK
    except Exception as exc:  # an internal error: say so, with a traceback only on request
        if os.environ.get("TRUSBOT_DEBUG"):
            raise
        print(f"trusbot: internal error ({type(exc).__name__}): {exc}. "
              "Set TRUSBOT_DEBUG=1 for a traceback and report it.", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
