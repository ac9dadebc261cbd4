"""The files of a command, declared with its arguments, and the one check made on them.

A command module adds each file argument through :func:`input_file`, :func:`output_file`
or :func:`output_folder` (not a bare ``add_argument``). :func:`trusbot.cli.main` then
calls :func:`check_command_files` on the parsed arguments of every command before its
handler runs: every output, and every file an output folder will hold, is compared
with every input by resolved path and inode (names, symbolic and hard links), and
every output file is checked writable (:func:`trusbot.io.outputs.check_outputs`). A
new command gets the check by declaring its files; ``tests/test_cli_files.py`` walks
every sub-command and fails on a file argument that was not declared.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Collection, Literal, Sequence

__all__ = ["FileRole", "input_file", "output_file", "output_folder", "file_role",
           "command_files", "check_command_files"]

#: The attribute of an argparse action that holds its :class:`FileRole`.
_ATTR = "trusbot_file"


@dataclass(frozen=True)
class FileRole:
    """What a file argument is to its command.

    Attributes
    ----------
    kind : {"input", "output", "folder"}
        Read, written, or a folder the command writes files into.
    suffixes : callable returning a collection of str, optional
        Allowed endings of an output (lower case with the dot), looked up when checked.
    holds : callable returning a sequence of str, optional
        For a folder: the files (relative paths) the command will write in it.
    names : tuple of str
        Values that are names, not files (``collect --protocol radial``).
    """

    kind: Literal["input", "output", "folder"]
    suffixes: Callable[[], Collection[str]] | None = None
    holds: Callable[[], Sequence[str]] | None = None
    names: tuple[str, ...] = ()


def _declare(parser: argparse._ActionsContainer, role: FileRole, flags: Sequence[str],
             kwargs: dict[str, Any]) -> argparse.Action:
    action = parser.add_argument(*flags, **kwargs)
    setattr(action, _ATTR, role)
    return action


def input_file(parser: argparse._ActionsContainer, *flags: str, names: Sequence[str] = (),
               **kwargs: Any) -> argparse.Action:
    """Add an input file argument (``add_argument`` arguments otherwise); ``names`` are values
    that name something built in rather than a file."""
    return _declare(parser, FileRole("input", names=tuple(names)), flags, kwargs)


def figure_suffixes() -> Collection[str]:
    """The formats a figure is written in (:data:`trusbot.report.figures.FIGURE_SUFFIXES`)."""
    from ..report.figures import FIGURE_SUFFIXES
    return FIGURE_SUFFIXES


def output_file(parser: argparse._ActionsContainer, *flags: str,
                suffixes: Callable[[], Collection[str]] | None = None, **kwargs: Any) -> argparse.Action:
    """Add an output file argument; ``suffixes`` (e.g. :func:`figure_suffixes`) restricts its ending."""
    return _declare(parser, FileRole("output", suffixes=suffixes), flags, kwargs)


def output_folder(parser: argparse._ActionsContainer, *flags: str, holds: Callable[[], Sequence[str]],
                  **kwargs: Any) -> argparse.Action:
    """Add an output folder argument, into which the command writes the files ``holds()``."""
    return _declare(parser, FileRole("folder", holds=holds), flags, kwargs)


def file_role(action: argparse.Action) -> FileRole | None:
    """The :class:`FileRole` of an argparse action, or None for an argument that is no file."""
    return getattr(action, _ATTR, None)


def _label(action: argparse.Action) -> str:
    return action.option_strings[0] if action.option_strings else str(action.metavar or action.dest)


def _values(value: Any) -> list[str]:
    if value is None:
        return []
    if isinstance(value, (list, tuple)):
        return [str(v) for v in value]
    return [str(value)]


def command_files(parser: argparse.ArgumentParser, args: argparse.Namespace):
    """The files of a parsed command: ``(outputs, inputs, contents, suffixes)``.

    ``outputs`` and ``inputs`` map a label (``--out``, ``CSV``) to a path; ``contents`` maps a
    folder's label to the paths of the files it will hold; ``suffixes`` the labels of outputs
    with restricted endings to those endings.
    """
    outputs: dict[str, str] = {}
    inputs: dict[str, str] = {}
    contents: dict[str, list[Path]] = {}
    suffixes: dict[str, Collection[str]] = {}
    seen: set[str] = set()
    for action in parser._actions:
        role = file_role(action)
        if role is None or action.dest in seen or not hasattr(args, action.dest):
            continue
        seen.add(action.dest)
        for k, path in enumerate(_values(getattr(args, action.dest))):
            label = _label(action) + (f" #{k + 1}" if k else "")
            if role.kind == "input":
                if path not in role.names:
                    inputs[label] = path
            elif role.kind == "output":
                outputs[label] = path
                if role.suffixes is not None:
                    suffixes[label] = role.suffixes()
            else:
                assert role.holds is not None
                if path == "":
                    from ..errors import DataFileError
                    raise DataFileError("''", f"{label}: an empty path names no folder")
                contents[label] = [Path(path) / name for name in role.holds()]
    return outputs, inputs, contents, suffixes


def check_command_files(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """The one check of a command's files, made before its handler does any work.

    Raises
    ------
    OutputFileError
        An output (or a file an output folder will hold) is an input or another output,
        or cannot be written (:func:`trusbot.io.outputs.check_outputs`).
    DataFileError
        An empty path.
    """
    from ..io.outputs import check_outputs
    outputs, inputs, contents, suffixes = command_files(parser, args)
    check_outputs(outputs, inputs, suffixes=suffixes, contents=contents)
