"""What every command module shares: options, exit codes, loading inputs, printing.

A command module (``cli/NAME.py``) defines ``register(commands)`` and adds its sub-commands
with :func:`add_command` (or a group of them with :func:`add_group`); each handler takes the
parsed arguments and returns an exit code.

Files are named the same way by every command: the data a command reads by its place
(``calibrate stage CSV``, ``fk CSV``), the calibration by ``--params CAL``, the geometry by
``--config``, what the command makes by ``--out`` (a file, or a folder for ``demo``), a drawing
beside a printed result by ``--figure``. An old name stays accepted, hidden from ``--help``
(:func:`._parser.hidden_alias`: ``fk --in``, ``view --figure``).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from typing import TYPE_CHECKING, Callable, Mapping, Sequence

from ..errors import TrusbotError
from ._files import check_command_files, input_file, output_file
from ._parser import TrusbotParser

if TYPE_CHECKING:
    from ..io import LoadedCalibration
    from ..params import Calibration, RobotGeometry

__all__ = ["check_command_files", "EXIT_OK", "EXIT_INTERNAL", "EXIT_BAD_INPUT", "EXIT_UNREACHABLE", "EXIT_INTERRUPTED",
           "Handler", "Commands", "add_command", "add_group", "geometry", "calibration",
           "print_json", "Progress", "configure_logging", "SEED_MAX", "seed", "port", "number", "count",
           "coordinate", "COORDINATE_MAX_MM",
           "check_files", "load_params", "calibration_used", "stage_of", "robot_id", "provenance"]

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT, EXIT_UNREACHABLE = 0, 1, 2, 3
#: 128 + SIGINT, as shells report a command ended by Ctrl-C.
EXIT_INTERRUPTED = 130

Handler = Callable[[argparse.Namespace], int]
Commands = "argparse._SubParsersAction[argparse.ArgumentParser]"  # what register() receives

_CONFIG_HELP = "robot geometry TOML (default: the design geometry, DESIGN.md §3)"


def _common_options() -> argparse.ArgumentParser:
    # SUPPRESS: a --config given before the command is kept unless repeated after it.
    p = TrusbotParser(add_help=False)
    input_file(p, "--config", metavar="GEOMETRY.toml", default=argparse.SUPPRESS, help=_CONFIG_HELP)
    p.add_argument("--robot-id", metavar="NAME", default=argparse.SUPPRESS,
                   help="the robot's name (default: [robot] id of --config): written into the "
                   "calibrations made, checked against those used")
    p.add_argument("--allow-other-robot", action="store_true", default=argparse.SUPPRESS,
                   help="use a --params calibration made for another robot id")
    return p


_COMMON = _common_options()


def add_top_level_config(parser: argparse.ArgumentParser) -> None:
    """``--config`` before the command (after it, :func:`add_command` accepts it too)."""
    input_file(parser, "--config", metavar="GEOMETRY.toml", default=None, help=_CONFIG_HELP)


def add_command(commands: argparse._SubParsersAction, name: str, handler: Handler, *, help: str,
                description: str | None = None, logs: bool = False,
                log_level: int = logging.WARNING) -> argparse.ArgumentParser:
    """Add the sub-command ``name`` run by ``handler``.

    ``logs`` adds ``-v/--verbose`` and ``--log-file``; the command then logs to stderr at
    ``log_level`` and below it by each ``-v`` (:func:`main` sets this up and removes it after).
    File arguments are added with :func:`~._files.input_file`, :func:`~._files.output_file`
    or :func:`~._files.output_folder`: :func:`main` checks them before ``handler`` runs.
    """
    p = commands.add_parser(name, help=help, description=description or help, parents=[_COMMON])
    p.set_defaults(handler=handler, command_parser=p)
    if logs:
        p.set_defaults(log_level=log_level)
        p.add_argument("-v", "--verbose", action="count", default=0,
                       help="more log messages on stderr (-v info, -vv debug)")
        output_file(p, "--log-file", metavar="FILE",
                    help="also append the log (at debug level) to FILE")
    return p


def add_group(commands: argparse._SubParsersAction, name: str, *,
              help: str) -> argparse._SubParsersAction:
    """Add ``name KIND ...`` whose kinds are added to the returned object with :func:`add_command`."""
    p = commands.add_parser(name, help=help, description=help, parents=[_COMMON])
    return p.add_subparsers(dest=f"{name.replace('-', '_')}_kind", required=True, metavar="KIND")


def configure_logging(args: argparse.Namespace) -> list[logging.Handler]:
    """Log to stderr at the command's level lowered by each ``-v``, and to ``--log-file``.

    Returns the handlers added to the root logger (for the caller to remove).
    """
    level = max(logging.DEBUG, args.log_level - 10 * args.verbose)
    fmt = logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s")
    root = logging.getLogger()
    stderr = logging.StreamHandler(sys.stderr)
    stderr.setLevel(level)
    stderr.setFormatter(fmt)
    handlers: list[logging.Handler] = [stderr]
    log_file = getattr(args, "log_file", None)
    if log_file:  # checked, with every other file of the command, by check_command_files
        try:  # delay: the file is made at the first message, not by a command that fails first
            file = logging.FileHandler(log_file, mode="a", encoding="utf-8", delay=True)
        except OSError as exc:
            raise TrusbotError(f"--log-file {log_file}: cannot open it ({exc.strerror or exc})") from None
        file.setLevel(logging.DEBUG)
        file.setFormatter(fmt)
        handlers.append(file)
    for h in handlers:
        root.addHandler(h)
    root.setLevel(min(h.level for h in handlers))
    return handlers


#: Largest ``--seed`` (seeds are integers in [0, SEED_MAX]).
SEED_MAX = 2**32 - 1


def _digits(text: str, what: str) -> str:
    """``text`` if it is written as a plain number: Python's ``int()`` and ``float()`` also take
    ``1_000`` and surrounding blanks, which a typed number never means
    (:func:`trusbot.io.reading.parse_number`)."""
    from ..io.reading import parse_number
    try:
        ok = text == text.strip() and bool(text) and parse_number(text) is not None
    except ValueError:
        ok = False
    if not ok:
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}")
    return text


def count(low: int, high: int) -> Callable[[str], int]:
    """argparse type of an integer in [low, high]."""
    def parse(text: str) -> int:
        try:
            value = int(_digits(text, "an integer"))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{text} is outside [{low}, {high}]")
        return value
    parse.__name__ = "count"
    return parse


#: argparse type of ``--seed``: an integer in [0, :data:`SEED_MAX`].
seed = count(0, SEED_MAX)
seed.__name__ = "seed"
#: argparse type of a TCP port: an integer in [0, 65535] (0: any free port).
port = count(0, 65535)
port.__name__ = "port"


def number(low: float, high: float, *, low_open: bool = False, unit: str = "") -> Callable[[str], float]:
    """argparse type of a finite float in [low, high] (or (low, high] with ``low_open``).

    Written as a plain number (no ``1_000``); ``-0`` is 0.

    >>> number(0, 10)("-0")
    0.0
    """
    shown = f"{'(' if low_open else '['}{low:g}, {high:g}]{' ' + unit if unit else ''}"

    def parse(text: str) -> float:
        try:
            value = float(_digits(text, "a number"))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not (math.isfinite(value) and (low < value if low_open else low <= value) and value <= high):
            raise argparse.ArgumentTypeError(f"{text} is outside {shown}")
        return value + 0.0  # -0.0 is 0.0
    parse.__name__ = "number"
    return parse


#: Largest |coordinate| a command takes, mm: no point of a robot mounted at a patient lies 10 m
#: from its base (a larger one is a typo or a unit slip; nearer ones get the planner's limits).
COORDINATE_MAX_MM = 1e4

#: argparse type of a coordinate in mm (``--target``, ``--image``, ...).
coordinate = number(-COORDINATE_MAX_MM, COORDINATE_MAX_MM, unit="mm")
coordinate.__name__ = "coordinate"


#: Help of every flag that gives a tracker's σ per axis (``--sigma-mm``; the library's ``sigma_mm``).
TRACKER_SIGMA_HELP = "tracker σ per axis (mm"


#: Help of every ``--truth`` flag (the twin's true errors).
TRUTH_HELP = ("the twin's true errors (default: twin_truth, the paper's Table 5 for the positioner "
              "plus the probe and needle errors trusbot assumes)")


def add_tracker_sigma(s: argparse.ArgumentParser) -> None:
    """``--sigma-mm``: the twin's tracker σ per axis, mm; ``--noise-mm`` kept as a hidden alias."""
    kind = number(0, 10, unit="mm")
    s.add_argument("--sigma-mm", type=kind, default=None,
                   help=f"{TRACKER_SIGMA_HELP}, in [0, 10], default 0.015)")
    # the flag's former name: still accepted, no longer shown
    s.add_argument("--noise-mm", dest="sigma_mm", type=kind, default=None, help=argparse.SUPPRESS)


def check_files(args: argparse.Namespace, *, outputs: Mapping[str, str | None] = {},
                inputs: Mapping[str, str | None] = {}) -> None:
    """The command's files checked again, with files only known at run time added.

    :func:`trusbot.cli.main` already checks every declared file argument before the
    handler runs (:func:`~._files.check_command_files`); a handler calls this only for a
    file that is no argument of its own, and gets the same one check over all of them.
    """
    from ..io.outputs import check_outputs
    from ._files import command_files
    declared_out, declared_in, contents, suffixes = command_files(args.command_parser, args)
    check_outputs({**declared_out, **outputs}, {**declared_in, **inputs}, suffixes=suffixes,
                  contents=contents)


def stage_of(args: argparse.Namespace, path: str) -> str:
    """``--stage``, or when it is omitted the ``stage=`` tag of the file at ``path``.

    A ``--stage`` the tag contradicts is refused by the file's reader
    (:func:`trusbot.io.measurements.check_stage_tag`).

    Raises
    ------
    TrusbotError
        No ``--stage`` and no tag to take it from.
    """
    if args.stage is not None:
        return str(args.stage)
    from ..io import read_table
    from ..params import STAGE_NAMES
    tagged = read_table(path, (), what="rows").tags.get("stage")
    if tagged not in STAGE_NAMES:
        raise TrusbotError(f"{path} carries no stage tag ('# trusbot: ... stage=top' line): "
                           f"give --stage {'|'.join(STAGE_NAMES)}")
    print(f"trusbot: --stage {tagged}, from the stage= tag of {path}", file=sys.stderr)
    return str(tagged)


def geometry(args: argparse.Namespace) -> RobotGeometry:
    """The geometry of ``--config`` (its ``[robot]`` checked by the one read), or the design geometry."""
    from ..io.geometry_file import read_geometry
    from ..params import RobotGeometry
    if args.config is None:
        return RobotGeometry()
    return read_geometry(args.config)


def calibration(path: str | None) -> Calibration:
    """The calibration file at ``path``, or the nominal model (no errors)."""
    from ..params import Calibration
    if path is None:
        return Calibration()
    from ..io import read_calibration
    return read_calibration(path)


def simulation_robot(args: argparse.Namespace, experiment: str):
    """The twin of ``simulate EXPERIMENT`` (:func:`trusbot.twin.simulation_twin`) from its flags.

    ``--seed``, ``--config``, ``--truth``, ``--scenario`` and ``--sigma-mm`` (the tracker's
    default when not given).
    """
    from ..twin import simulation_twin
    truth = calibration(args.truth) if args.truth else None
    options = {} if args.sigma_mm is None else {"sigma_mm": args.sigma_mm}
    return simulation_twin(experiment, rng=args.seed, geometry=geometry(args), truth=truth,
                           scenario=args.scenario, **options)


def robot_id(args: argparse.Namespace) -> str | None:
    """The robot in use: ``--robot-id``, else ``[robot] id`` of ``--config``, else None (unknown)."""
    from ..io import check_robot_id, config_robot_id
    given = getattr(args, "robot_id", None)
    if given is not None:
        return check_robot_id(given)
    return config_robot_id(getattr(args, "config", None))


def load_params(path: str | None, robot: RobotGeometry,
                args: argparse.Namespace | None = None) -> LoadedCalibration:
    """The calibration of ``--params`` with its :class:`~trusbot.io.CalibrationSource`.

    With ``args``, a calibration of another robot id than :func:`robot_id`'s is refused
    (:class:`~trusbot.errors.OtherRobotError`) unless ``--allow-other-robot``.
    """
    from ..io import check_robot, load_calibration
    loaded = load_calibration(path, robot)
    if args is not None and path is not None:
        check_robot(loaded.source.robot_id, robot_id(args), path,
                    allow_other=getattr(args, "allow_other_robot", False))
    return loaded


def provenance(args: argparse.Namespace, robot: RobotGeometry, data_files: Sequence[str],
               started_from: LoadedCalibration | None = None):
    """The :class:`~trusbot.io.Provenance` of a calibration a command writes from ``data_files``.

    ``started_from``: the ``--params`` calibration it began with (None or nominal: none).
    """
    from ..io import Provenance
    parent = started_from.source if started_from is not None and not started_from.source.is_nominal else None
    return Provenance.create(robot_id=robot_id(args), geometry=robot, data_files=tuple(data_files),
                             started_from=None if parent is None else parent.path,
                             parent=None if parent is None else parent.provenance)


def calibration_used(loaded: LoadedCalibration, needed: Sequence[str], what: str) -> dict:
    """Warn on stderr about needed parts the file lacks; the ``calibration`` field of --json.

    Parameters
    ----------
    loaded : LoadedCalibration
    needed : parts the computation uses (``stages.top``, ``stages.bottom``, ``assembly``)
    what : the command, for the warning
    """
    warning = loaded.source.warning(needed, what)
    if warning:
        print(f"trusbot: warning: {warning}", file=sys.stderr)
    return loaded.source.to_dict(needed=needed)


def print_json(obj: object) -> None:
    """Print ``obj`` as indented JSON (numpy values converted)."""
    from ..io.json_values import json_default
    print(json.dumps(obj, indent=2, default=json_default))


class Progress:
    """A tqdm bar on stderr for a terminal, nothing otherwise (and never with --json).

    It is a :class:`trusbot.progress.Progress`: ``bar(done, total)``.
    """

    def __init__(self, enabled: bool, desc: str) -> None:
        self.bar = None
        if enabled and sys.stderr.isatty():
            from tqdm import tqdm
            self.bar = tqdm(desc=desc, unit="it", file=sys.stderr, leave=False)

    def __call__(self, done: int, total: int) -> None:
        if self.bar is not None:
            if self.bar.total != total:
                self.bar.total = total
            self.bar.update(done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
