"""``serve``: the BRP workphase OpenIGTLink server for 3D Slicer."""

from __future__ import annotations

import argparse
import logging
import sys

from ..errors import TrusbotError
from ..twin import SCENARIOS
from ._common import (EXIT_OK, add_command, calibration_used, check_files, geometry, load_params,
                      number, port, seed)
from ._files import input_file, output_folder


def register(commands: argparse._SubParsersAction) -> None:
    s = add_command(commands, "serve", _cmd_serve, logs=True, log_level=logging.INFO,
                    help="OpenIGTLink robot server (BRP workphases) over the twin or the robot, for 3D Slicer")
    s.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1: this machine only)")
    s.add_argument("--port", type=port, default=18944, help="TCP port (default 18944; 0: any free)")
    input_file(s, "--params", metavar="CAL", help="calibration the robot plans with")
    s.add_argument("--robot", default="twin", metavar="twin|ads://AMS_NET_ID:PORT@HOST[:TCP_PORT]",
                   help="the robot: the twin in process (default), or the TwinCAT PLC over ADS "
                        "(trusbot sim serves one; --scenario, --seed, --speed are the twin's)")
    s.add_argument("--scenario", choices=tuple(SCENARIOS), default="ideal",
                   help="unmodeled effects of the twin (default ideal, unlike simulate: "
                        "a server plans with the model it is given)")
    s.add_argument("--seed", type=seed, default=0, help="seed of the twin (default 0)")
    s.add_argument("--speed", type=number(0, 1e6, low_open=True), default=10.0,
                   help="simulated seconds per second (in (0, 1e6], default 10)")
    s.add_argument("--heartbeat-s", type=number(0, 86400), default=10.0,
                   help="stop motion if the navigator sends nothing this long during a move "
                        "(s; default 10, 0: off)")
    s.add_argument("--idle-timeout-s", type=number(0, 86400), default=30.0,
                   help="close the link of a navigator that sends nothing this long, so that one "
                        "silent process cannot hold the only link (s; default 30, 0: never)")
    s.add_argument("--allow", action="append", metavar="HOST", default=None,
                   help="serve only this navigator address (repeat for more); required with a "
                        "--host beyond this machine")
    output_folder(s, "--record", metavar="DIR", holds=lambda: ("joint_log.json",),
                   help="write the session's joints to DIR/joint_log.json when the server stops "
                        "(play it back with: trusbot view --log DIR/joint_log.json --out FILE.gif)")
    s.add_argument("--allow-takeover", action="store_true",
                   help="let a new connection replace the connected navigator (its session ends and "
                        "motion stops, as on a lost link); default: refuse the newcomer")


def _cmd_serve(args: argparse.Namespace) -> int:
    try:
        from ..igtl import BRPServer
        from ..igtl.needle_feedback import NeedleFeedbackController
    except ImportError as exc:
        raise TrusbotError(f"trusbot serve needs the slicer extra ({exc.name} is missing): "
                           "pip install 'trusbot[slicer]'") from None
    from ..igtl.server import check_listening
    from ..twin import VirtualRobot, WallClock
    check_listening(args.host, args.allow)  # before anything is opened
    check_files(args, inputs={"--params": args.params})
    record = None
    if args.record:
        from pathlib import Path

        from ..io.outputs import check_output
        folder = Path(args.record)
        if not folder.is_dir():
            if folder.exists() or not folder.parent.is_dir():
                raise TrusbotError(f"--record {folder}: not a folder, and cannot be made here")
            folder.mkdir()
        record = check_output(folder / "joint_log.json", label="--record")
    robot_geometry = geometry(args)
    if args.robot != "twin":
        from ._robots import open_robot
        robot = open_robot(args.robot, geometry=robot_geometry)
    else:
        robot = VirtualRobot(robot_geometry, scenario=args.scenario, rng=args.seed,
                             clock=WallClock(speed=args.speed))
    loaded = load_params(args.params, robot_geometry, args)
    calibration_used(loaded, ["stages.top", "stages.bottom", "assembly"], "serve (planning)")
    print(f"trusbot serve: plans with {loaded.source.describe()}", file=sys.stderr)
    if record is not None:
        from ..viz.motion import JointRecorder
        robot = JointRecorder(robot)
    controller = NeedleFeedbackController(robot, robot_geometry, loaded.calibration)
    if args.allow:
        print(f"trusbot serve: navigators allowed: {', '.join(args.allow)}", file=sys.stderr)
    try:
        server = BRPServer(controller, args.host, args.port, heartbeat_s=args.heartbeat_s or None,
                           idle_timeout_s=args.idle_timeout_s or None, allow=args.allow,
                           allow_takeover=args.allow_takeover).start()
    except OSError as exc:
        robot.close()
        raise TrusbotError(f"cannot listen on {args.host}:{args.port}: "
                           f"{exc.strerror or exc}") from None
    what = f"twin, scenario {args.scenario}" if args.robot == "twin" else args.robot
    print(f"trusbot serve: BRP robot ({what}) on {args.host}:{server.port}; "
          "Ctrl-C to stop", file=sys.stderr)
    import signal
    signal.signal(signal.SIGTERM, lambda *_: server.request_stop())
    try:
        server.serve_forever()
    finally:
        robot.close()  # a PLC link stops the robot and ends its watchdog
        if record is not None:
            _write_joint_log(robot, record)
    return EXIT_OK


def _write_joint_log(recorder, path) -> None:
    import json

    from ..io import write_text_atomic
    motion = recorder.motion()
    if len(motion) == 0:
        print(f"trusbot serve: nothing recorded (the robot was never homed); {path} not written",
              file=sys.stderr)
        return
    write_text_atomic(path, json.dumps(motion.to_dict()) + "\n")
    print(f"trusbot serve: {len(motion)} joint samples over {motion.time_s[-1]:.1f} s written to {path}",
          file=sys.stderr)
