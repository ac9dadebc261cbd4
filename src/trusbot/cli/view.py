"""``view``: a 3D drawing of the robot at a joint vector, a plan or a recorded session."""

from __future__ import annotations

import argparse
import math

from ..errors import TrusbotError
from ._common import EXIT_OK, add_command, calibration, count, geometry, number
from ._files import input_file, output_file
from ._parser import hidden_alias

_STILL = (".png", ".svg", ".pdf")
_MOVING = (".gif", ".mp4")


def register(commands) -> None:
    from ..params import JOINT_NAMES
    s = add_command(
        commands, "view", _cmd_view,
        help="draw the robot in 3D (PNG/SVG/PDF) or animate the insertion (GIF/MP4)",
        description="Draw the robot from its kinematics: both scissor stages with their joints, "
        "the needle driver and needle, the probe with its image planes, and the target and "
        "planned path of a plan. A .gif/.mp4 animates the insertion sequence (retract, align, "
        "insert) from home to the joints or plan, as the digital twin moves; with --log it "
        "plays back a recorded session (serve --record).")
    src = s.add_mutually_exclusive_group(required=True)
    src.add_argument("--joints", nargs="+", type=number(-1e4, 1e4), action="append", metavar="Q",
                     help=f"the 8 joint values in the order {' '.join(JOINT_NAMES)} (rad and mm); "
                     "repeat to draw several poses (earlier ones dashed)")
    input_file(src, "--plan-json", metavar="FILE",
                     help="what 'plan --json' writes: draws the planned pose, target and path")
    input_file(src, "--log", metavar="FILE",
                     help="a joint log (serve --record): the first and last pose, or all as an animation")
    out = output_file(s, "--out", required=True, metavar="FILE", suffixes=lambda: (*_STILL, *_MOVING),
                   help=f"output: {', '.join(_STILL)} (a still) or {', '.join(_MOVING)} (an animation)")
    hidden_alias(s, "--figure", of=out)  # the name of a drawing in plan, verify, workspace
    input_file(s, "--params", metavar="CAL",
               help="calibration file: draw the calibrated model (default: nominal)")
    s.add_argument("--workspace", action="store_true",
                   help="also draw the insertion circles and the reachable cone at the insertion plane "
                   "(always on with --plan-json)")
    s.add_argument("--no-labels", action="store_true", help="do not name the linkage points")
    s.add_argument("--max-frames", type=count(7, 600), default=60,
                   help="animation: at most this many frames (7-600, default 60)")
    s.add_argument("--fps", type=count(1, 60), default=8, help="animation: frames per second (1-60, default 8)")


def _joint_vectors(rows: list[list[float]]):
    import numpy as np

    from ..params import JOINT_NAMES
    for k, row in enumerate(rows):
        if len(row) != len(JOINT_NAMES):
            which = f" (pose {k + 1})" if len(rows) > 1 else ""
            raise TrusbotError(f"--joints needs {len(JOINT_NAMES)} values{which}, got {len(row)}: "
                               f"{' '.join(JOINT_NAMES)} (rad and mm)")
    return np.array(rows, dtype=float)


def _cmd_view(args: argparse.Namespace) -> int:
    from ..io.reading import load_json
    from ..kinematics import check_joint_limits

    suffix = args.out.rsplit(".", 1)[-1].lower() if "." in args.out else ""
    moving = f".{suffix}" in _MOVING
    robot = geometry(args)
    cal = calibration(args.params) if args.params else None
    labels = not args.no_labels

    from ..viz import (PlannedInsertion, insertion_animation, insertion_figure, motion_from_log,
                       robot_figure, save_figure, write_animation)
    if args.log:
        motion = motion_from_log(load_json(args.log, what="joint log"), args.log)
        for q in motion.joints:
            check_joint_limits(q, robot)
        if moving:
            n = write_animation(motion, args.out, robot, cal, workspace=args.workspace,
                                fps=args.fps, max_frames=args.max_frames)
            print(f"wrote {args.out}: {n} frames of the recorded {motion.time_s[-1]:.2f} s")
        else:
            fig, _ = robot_figure(motion.joints[[0, -1]], robot, cal, labels=labels,
                                  pose_labels=["first", "last"], workspace=args.workspace)
            save_figure(fig, args.out)
            print(f"wrote {args.out}")
        return EXIT_OK

    if args.plan_json:
        plan = PlannedInsertion.from_dict(load_json(args.plan_json, what="plan JSON"), args.plan_json)
        target = plan.joints
    else:
        poses = _joint_vectors(args.joints)
        plan = None
        target = poses[-1]
    check_joint_limits(target, robot)
    if not moving:
        if plan is not None:
            fig = insertion_figure(plan, robot, cal)
        else:
            for q in poses:
                check_joint_limits(q, robot)
            fig, _ = robot_figure(poses, robot, cal, labels=labels, workspace=args.workspace,
                                  title=_pose_title(target) if len(poses) == 1 else None)
        save_figure(fig, args.out)
        print(f"wrote {args.out}")
        return EXIT_OK

    from ..twin import VirtualRobot
    from ..viz import record_insertion
    twin = VirtualRobot(robot, truth=cal, scenario="ideal", rng=0)
    twin.home()
    motion = record_insertion(twin, target, max_frames=args.max_frames)
    if plan is not None:
        n = insertion_animation(motion, plan, args.out, robot, cal, fps=args.fps,
                                max_frames=args.max_frames)
    else:
        n = write_animation(motion, args.out, robot, cal, workspace=args.workspace, fps=args.fps,
                            max_frames=args.max_frames)
    print(f"wrote {args.out}: {n} frames, {motion.time_s[-1]:.2f} s of simulated motion "
          "from home (retract, align, insert)")
    return EXIT_OK


def _pose_title(q) -> str:
    """The joints in a line: degrees for angles, mm for lengths."""
    from ..params import JOINT_NAMES
    parts = [f"{n.rsplit('_', 1)[0]} {math.degrees(v):.1f}°" if n.endswith("_rad")
             else f"{n.rsplit('_', 1)[0]} {v:.1f} mm" for n, v in zip(JOINT_NAMES, q)]
    return ", ".join(parts[:2]) + "\n" + ", ".join(parts[2:6]) + "\n" + ", ".join(parts[6:])
