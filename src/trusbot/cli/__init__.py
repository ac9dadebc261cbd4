"""The ``trusbot`` command line (DESIGN.md §8).

Each command parses its arguments and calls library functions. Exit codes: 0 ok, 2 bad input,
3 unreachable, 1 internal error, 130 interrupted (Ctrl-C); user mistakes never print a
traceback (set ``TRUSBOT_DEBUG=1`` to see one for internal errors).

One module per command group (``cli/kinematics.py``, ``cli/twin.py``, ...); each defines
``register(commands)``, adding its sub-commands with :func:`._common.add_command`. A new module
in this package is found without editing this file (modules starting with ``_`` are helpers).
Every command's file arguments are checked here, before its handler runs: no output is one
of its inputs (:mod:`._files`).
Command modules import the library inside their handlers, so that ``trusbot --help`` and the
light commands start fast.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import pkgutil
import signal
import sys
import threading
from typing import Sequence

from ..errors import TrusbotError, UnreachableError
from ._common import (EXIT_BAD_INPUT, EXIT_INTERNAL, EXIT_INTERRUPTED, EXIT_OK,
                      EXIT_UNREACHABLE, add_top_level_config, check_command_files, configure_logging)
from ._parser import TrusbotParser

__all__ = ["main", "EXIT_OK", "EXIT_INTERNAL", "EXIT_BAD_INPUT", "EXIT_UNREACHABLE",
           "EXIT_INTERRUPTED"]

#: Command modules listed first in ``--help``, in this order; others follow by name.
_FIRST = ("kinematics", "twin", "calibration", "serve", "demo")


def _command_modules() -> list[str]:
    found = {m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_")}
    return [m for m in _FIRST if m in found] + sorted(found - set(_FIRST))


def _version() -> str:
    from .. import __version__
    return __version__


def _parser() -> argparse.ArgumentParser:
    p = TrusbotParser(
        prog="trusbot", description="Kinematics, planning, calibration (InfoPSO) and a digital "
        "twin of an 8-DOF TRUS-guided prostate needle robot. Units: mm and rad unless a flag "
        "says otherwise. Exit codes: 0 ok, 2 bad input, 3 unreachable, 1 internal error, "
        "130 interrupted.")
    p.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    add_top_level_config(p)
    commands = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in _command_modules():
        importlib.import_module(f"{__name__}.{name}").register(commands)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI on ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:  # argparse: 0 for --help/--version, 2 for usage errors
        return int(exc.code or 0)
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    handlers: list[logging.Handler] = []
    previous_sigterm = _sigterm_as_interrupt()
    try:
        check_command_files(args.command_parser, args)  # before any work, logging included
        if hasattr(args, "log_level"):
            handlers = configure_logging(args)
        return int(args.handler(args))
    except UnreachableError as exc:
        print(f"trusbot: unreachable: {exc}", file=sys.stderr)
        return EXIT_UNREACHABLE
    except TrusbotError as exc:
        print(f"trusbot: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("trusbot: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        return EXIT_OK
    except Exception as exc:  # an internal error: say so, with a traceback only on request
        if os.environ.get("TRUSBOT_DEBUG"):
            raise
        print(f"trusbot: internal error ({type(exc).__name__}): {exc}. "
              "Set TRUSBOT_DEBUG=1 for a traceback and report it.", file=sys.stderr)
        return EXIT_INTERNAL
    finally:
        if previous_sigterm is not None:
            signal.signal(signal.SIGTERM, previous_sigterm)
        if handlers:
            from ..drivers.adslib_log import sync_library_log
            sync_library_log()  # the ADS library's last lines reach these handlers first
        for h in handlers:
            logging.getLogger().removeHandler(h)
            h.close()


def _interrupted(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def _sigterm_as_interrupt():
    """SIGTERM (``kill``, a service manager) stops a command like Ctrl-C: cleanup runs, so an
    interrupted write leaves neither a truncated output nor its temporary file. Only where
    SIGTERM has its default action (commands install their own as they need); returns the
    handler to restore, or None."""
    if threading.current_thread() is not threading.main_thread():
        return None
    if signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        return None
    return signal.signal(signal.SIGTERM, _interrupted)
