"""``sim`` and ``collect``: the twin behind ADS and OpenIGTLink, and data collection on a robot."""

from __future__ import annotations

import argparse
import sys

from ..errors import TrusbotError
from ..params import STAGE_NAMES
from .imaging import add_sim_image_options, sim_image_stream
from ._common import (EXIT_INTERRUPTED, EXIT_OK, TRUTH_HELP, add_command, add_group, add_tracker_sigma, calibration,
                      check_files, count, geometry, number, port, seed)
from ._files import input_file, output_file


def register(commands: argparse._SubParsersAction) -> None:
    s = add_command(commands, "sim", _cmd_sim, logs=True,
                    help="the twin behind the real protocols: its robot as a TwinCAT PLC over ADS, its "
                         "tracker as an OpenIGTLink stream (loopback); prints ads://... and igtl://... first")
    s.add_argument("--scenario", choices=("ideal", "paper"), default="paper",
                   help="unmodeled effects of the twin (default paper)")
    s.add_argument("--seed", type=seed, default=0, help="seed of the twin (default 0)")
    input_file(s, "--truth", metavar="CAL", help=TRUTH_HELP)
    add_tracker_sigma(s)
    s.add_argument("--ads-port", type=port, default=48898,
                   help="AMS/TCP port on 127.0.0.1 (default 48898, TwinCAT's; 0: any free)")
    s.add_argument("--igtl-port", type=port, default=18945,
                   help="OpenIGTLink tracker stream port on 127.0.0.1 (default 18945; 0: any free)")
    s.add_argument("--speed", type=number(0, 1e6, low_open=True), default=1.0,
                   help="simulated seconds per wall second (in (0, 1e6], default 1: real time)")
    s.add_argument("--rate-hz", type=number(0, 1000, low_open=True), default=50.0,
                   help="tracker messages per tool and second (in (0, 1000], default 50)")
    s.add_argument("--plc", choices=("python", "st"), default="python",
                   help="the PLC program behind ADS: python (trusbot.sim.plc, default) or st (the "
                        "Structured Text of plc/, as it goes into TwinCAT, run on the twin's drives)")
    s.add_argument("--watchdog-s", type=number(0, 60, low_open=True), default=1.0,
                   help="the PLC stops the axes when trusbot's watchdog stands still this long (s, default 1)")
    s.add_argument("--inject", action="append", default=[], metavar="FAULT[@S][:ARG]",
                   help="inject a fault S seconds after start (default at once): drive_fault[:AXIS] "
                        "(during the next move or homing), homing_switch[:AXIS], plc_watchdog_stale, "
                        "link_drop[:REFUSE_S], panel_stop[:N] and hmi_stop[:N] (a stop from the machine's "
                        "panel / a second ADS client half-way through the N-th move after homing), "
                        "done_early[:N], moving_flag_late[:MS], encoder_nan|encoder_inf|encoder_negative|"
                        "encoder_frozen[:AXIS] (a JOINT_NAMES name or 1..8, default the needle insertion), "
                        "ack_never, done_never[:nan|huge|negative], out_of_view[:TOOL], "
                        "invalid_reading[:TOOL], in_view[:TOOL]; repeatable (see trusbot.sim.server)")
    add_sim_image_options(s)

    kinds = add_group(commands, "collect", help="run a protocol on a robot and record tracker measurements "
                      "(the CSV calibrate reads); interrupt-safe, --resume continues")
    s = add_command(kinds, "stage", _cmd_collect_stage, logs=True, help="one stage's tip positions")
    s.add_argument("--stage", choices=STAGE_NAMES, required=True, help="which stage")
    input_file(s, "--protocol", default="radial", metavar="radial|FILE", names=("radial", "pairs", "verification"),
                   help="the paper's 288-pose radial protocol (default), or a pose file "
                        "(design-poses output, or x_mm,y_mm targets)")
    _collect_options(s)
    s = add_command(kinds, "assembly", _cmd_collect_assembly, logs=True,
                    help="needle positions of the assembled robot (stage pairs)")
    s.add_argument("--protocol", default="pairs", choices=("pairs", "verification"),
                   help="the 141 calibration pairs (default) or the 100 verification pairs")
    _collect_options(s)


def _collect_options(s: argparse.ArgumentParser) -> None:
    s.add_argument("--robot", default="twin", metavar="twin|ads://AMS_NET_ID:PORT@HOST[:TCP_PORT]",
                   help="the robot (default twin: in process)")
    s.add_argument("--ads-timeout-s", type=number(0, 60, low_open=True, unit="s"), default=1.0,
                   help="how long one ADS request waits for the PLC's reply (s, in (0, 60], default 1); "
                        "a request is tried three times before the link counts as lost")
    s.add_argument("--tracker", default="twin", metavar="twin|igtl://HOST:PORT",
                   help="the tracker (default twin, with --robot twin only)")
    output_file(s, "--out", required=True, metavar="CSV", help="measurement file to write (or --resume)")
    s.add_argument("--resume", action="store_true", help="continue an interrupted collection in --out")
    s.add_argument("--reset", action="store_true",
                   help="reset a robot that reports a fault or a latched emergency stop, then home it")
    s.add_argument("--settle-s", type=number(0, 60, unit="s"), default=0.5,
                   help="wait after each move (s, in [0, 60], default 0.5)")
    s.add_argument("--samples", type=count(1, 1000), default=10,
                   help="tracker readings averaged per pose (1 to 1000, default 10)")
    s.add_argument("--max-scatter-mm", type=number(0, 10, low_open=True, unit="mm"), default=0.1,
                   help="sample a pose again when a reading lies farther from the mean (mm, default 0.1)")
    s.add_argument("--retries", type=count(0, 100), default=3,
                   help="samplings of a pose before stopping (0 to 100, default 3)")
    input_file(s, "--params", metavar="CAL", help="calibration the targets are commanded with (default nominal)")
    s.add_argument("--device", action="append", default=[], metavar="TOOL=NAME",
                   help="OpenIGTLink device name of a tool (top, bottom, ins, tip), e.g. "
                        "top=StylusToTracker; repeatable (defaults: TopStageToTracker, ...)")
    input_file(s, "--registration", metavar="FILE",
                   help="base_from_tracker: 4x4 rigid transform (mm) of the tracker frame into the "
                        "robot's (four rows of four numbers, or JSON); default identity")
    s.add_argument("--seed", type=seed, default=0, help="seed of the in-process twin (--robot twin)")
    s.add_argument("--scenario", choices=("ideal", "paper"), default="paper",
                   help="unmodeled effects of the in-process twin (default paper)")


def _collect_files(args: argparse.Namespace) -> None:
    """--out is checked before the robot moves, and is never one of the inputs (with --resume it
    is the file continued: that is its purpose, not an input)."""
    protocol = args.protocol if args.protocol not in ("radial", "pairs", "verification") else None
    check_files(args, outputs={"--out": args.out},
                inputs={"--protocol": protocol, "--params": args.params,
                        "--registration": args.registration})


def _cmd_sim(args: argparse.Namespace) -> int:
    import signal
    import threading

    from ..sim import SimServer, parse_injection
    from ..twin import OpticalTracker, VirtualRobot
    from ..twin.clock import WallClock
    check_files(args, inputs={"--truth": args.truth})
    injections = [parse_injection(text) for text in args.inject]
    truth = calibration(args.truth) if args.truth else None
    tracker = OpticalTracker(sigma_mm=0.015 if args.sigma_mm is None else args.sigma_mm)
    import numpy as np
    tracker.rng = np.random.default_rng([args.seed, 1])
    robot = VirtualRobot(geometry(args), truth=truth, scenario=args.scenario, tracker=tracker,
                         rng=args.seed, clock=WallClock(args.speed))
    try:
        server = SimServer(robot, ads_port=args.ads_port, igtl_port=args.igtl_port, rate_hz=args.rate_hz,
                           plc=args.plc, watchdog_timeout_s=args.watchdog_s)
    except OSError as exc:
        raise TrusbotError(f"cannot listen on 127.0.0.1 ({exc.strerror or exc}): another sim running? "
                           "--ads-port 0 --igtl-port 0 choose free ports") from None
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    with server, sim_image_stream(args, robot, server.plc.table.lock) as images:
        for inj in injections:
            server.schedule(inj)
        print(server.ads_url)
        print(server.igtl_url, flush=True)
        if images is not None:
            print(images.url, flush=True)
        program = "the ST program of plc/" if args.plc == "st" else "the Python PLC"
        print(f"trusbot sim: twin (scenario {args.scenario}, seed {args.seed}, speed {args.speed:g}) as a "
              f"TwinCAT PLC (docs/plc-interface.md; {program}) and its tracker as OpenIGTLink TRANSFORMs "
              f"({', '.join(server.stream.devices.values())}); Ctrl-C to stop", file=sys.stderr)
        try:
            while not stop.wait(0.5):
                pass
        except KeyboardInterrupt:
            pass
    return EXIT_OK


def _open(args: argparse.Namespace):
    """The robot and the tracker of a collect command."""
    from ._robots import open_robot, open_tracker
    from ..trackers.igtl import DEFAULT_DEVICES
    from ..trackers.registration import read_registration
    devices = dict(DEFAULT_DEVICES)
    for item in args.device:
        tool, sep, name = item.partition("=")
        if not sep or tool not in devices or not name:
            raise TrusbotError(f"--device {item!r}: expected TOOL=NAME with TOOL one of {', '.join(devices)}")
        devices[tool] = name
    if args.robot == "twin":
        robot = open_robot("twin", geometry=geometry(args), scenario=args.scenario, rng=args.seed)
    else:
        robot = open_robot(args.robot, geometry=geometry(args), request_timeout_s=args.ads_timeout_s)
    options: dict[str, object] = {}
    if args.tracker.startswith("igtl://"):
        options["devices"] = devices
        if args.registration:
            options["base_from_tracker"] = read_registration(args.registration)
    elif args.registration or args.device:
        raise TrusbotError("--registration and --device are for an igtl:// tracker")
    try:
        tracker = open_tracker(args.tracker, robot=robot, **options)
    except BaseException:
        robot.close()
        raise
    return robot, tracker


def _run(args: argparse.Namespace, run) -> int:
    from ..collect import CollectOptions
    options = CollectOptions(settle_s=args.settle_s, samples=args.samples,
                             max_scatter_mm=args.max_scatter_mm, retries=args.retries)
    robot, tracker = _open(args)
    bar = None

    def progress(done: int, total: int) -> None:
        """A bar with ETA on a terminal, its rate from this run's poses only (not a resumed file's)."""
        nonlocal bar
        if not sys.stderr.isatty():
            return
        if bar is None:
            from tqdm import tqdm
            bar = tqdm(desc=f"collect {args.out}", unit="pose", file=sys.stderr, total=total,
                       initial=done - 1)
        bar.update(1)

    import signal

    def _terminate(*_):  # SIGTERM as Ctrl-C: stop the robot, keep the file
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _terminate)
    try:
        result = run(robot, tracker, options, progress)
    except KeyboardInterrupt:
        try:
            robot.stop()
        except TrusbotError:
            pass
        print(f"trusbot collect: interrupted; {args.out} holds every pose taken so far: "
              "run again with --resume to continue", file=sys.stderr)
        return EXIT_INTERRUPTED
    except TrusbotError as exc:
        raise TrusbotError(f"collection stopped: {exc} ({args.out} holds every pose taken so far: "
                           "--resume continues)") from None
    finally:
        if bar is not None:
            bar.close()
        tracker.close()
        robot.close()
    per_pose = f", {result.seconds_per_pose:.3f} s per pose" if result.taken else ""
    print(f"trusbot collect: {args.out}: {result.done_before + result.taken} of {result.total} poses "
          f"({result.taken} now, {result.rejected} samplings rejected{per_pose})", file=sys.stderr)
    return EXIT_OK


def _cmd_collect_stage(args: argparse.Namespace) -> int:
    from ..collect import collect_stage, stage_protocol_named
    _collect_files(args)
    protocol, tag = stage_protocol_named(args.protocol, geometry(args).stage(args.stage))
    cal = calibration(args.params)
    return _run(args, lambda robot, tracker, options, progress: collect_stage(
        robot, tracker, args.stage, protocol, args.out, protocol_tag=tag, command_model=cal,
        resume=args.resume, reset=args.reset, options=options, progress=progress))


def _cmd_collect_assembly(args: argparse.Namespace) -> int:
    from ..collect import assembly_protocol_named, collect_assembly
    _collect_files(args)
    protocol, tag = assembly_protocol_named(args.protocol)
    cal = calibration(args.params)
    return _run(args, lambda robot, tracker, options, progress: collect_assembly(
        robot, tracker, protocol, args.out, protocol_tag=tag, command_model=cal,
        resume=args.resume, reset=args.reset, options=options, progress=progress))
