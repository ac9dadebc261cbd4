"""Checks on a command's output paths, made before any work is done (DESIGN.md §9).

No command overwrites one of its own inputs: an output that is the same file as an
input (by name, through a symbolic link or a hard link: the same device and inode)
is refused, as are two outputs naming one file; so is a file an output folder will
hold (``serve --record rec`` writes ``rec/joint_log.json``). The CLI calls
:func:`check_outputs` once per command, on the files its arguments declare
(:mod:`trusbot.cli._files`). An output must be writable where
it is asked for: its folder exists and is writable, and the name is not a folder,
a device or a FIFO. A command checks all of this first, so that a mistake costs no
computing time and leaves no file changed or created.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Collection, Mapping, Sequence

from ..errors import DataFileError, OutputFileError
from .atomic import resolve_output

__all__ = ["same_file", "check_output", "check_outputs"]

PathLike = str | os.PathLike


def same_file(a: PathLike, b: PathLike) -> bool:
    """True when ``a`` and ``b`` name one file (same device and inode, or one resolved path).

    >>> same_file(".", "./")
    True
    """
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet): compare where they lead
        return os.path.realpath(a) == os.path.realpath(b)


def check_output(path: PathLike, *, label: str = "--out",
                 suffixes: Collection[str] | None = None) -> Path:
    """Check that ``path`` can be written as an output; returns the file it will replace.

    Parameters
    ----------
    path : path
        The output file (a symbolic link is followed to its target).
    label : str
        How the user gave it (``"--out"``, ``"--figure"``), for the message.
    suffixes : collection of str, optional
        Allowed file name endings, lower case with the dot (``{".png", ".pdf"}``).

    Raises
    ------
    OutputFileError
        Missing, unwritable or non-folder folder; a folder, device or FIFO in its
        place; a suffix not in ``suffixes``.
    """
    shown = Path(path)
    if suffixes is not None:
        suffix = shown.suffix.lower()
        allowed = ", ".join(sorted(suffixes))
        if not suffix:
            raise OutputFileError(shown, f"{label} needs a file name ending in one of {allowed}")
        if suffix not in suffixes:
            raise OutputFileError(shown, f"{label}: '{shown.suffix}' is not a supported format; "
                                  f"use one of {allowed}")
    try:
        target = resolve_output(shown)
    except OutputFileError as exc:
        raise OutputFileError(shown, f"{label}: {exc.reason}") from None
    _probe_folder(shown, target.parent, label)
    return target


def _probe_folder(shown: Path, folder: Path, label: str) -> None:
    """Make and remove a temporary file in ``folder``: the only test of writability that holds
    for root, read-only mounts and pseudo file systems alike."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".trusbot-probe.", suffix=".tmp", dir=folder)
    except OSError as exc:
        raise OutputFileError(shown, f"{label}: cannot write in folder {folder}: "
                              f"{exc.strerror or exc}") from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)


def check_outputs(outputs: Mapping[str, PathLike | None],
                  inputs: Mapping[str, PathLike | None] = {}, *,
                  suffixes: Mapping[str, Collection[str]] = {},
                  contents: Mapping[str, Sequence[PathLike]] = {}) -> None:
    """Check every output of a command, and that none is one of its inputs or another output.

    Parameters
    ----------
    outputs : mapping of label to path or None
        ``{"--out": "cal.json", "--figure": None}``; None means not asked for.
    inputs : mapping of label to path or None
        ``{"CSV": "top.csv", "--params": "cal.json", "--config": None}``.
    suffixes : mapping of label to collection of str
        Allowed suffixes for some outputs (see :func:`check_output`).
    contents : mapping of label to sequence of paths
        The files each output folder will hold (``{"--record": ["rec/joint_log.json"]}``):
        compared with the inputs and outputs like them; their folder need not exist yet
        (the command makes it), so they are not probed for writability.

    Raises
    ------
    OutputFileError
        The first problem found, naming the output and, for a clash, the input.
    DataFileError
        An empty path (an unset shell variable, typically).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> f = pathlib.Path(tempfile.mkdtemp()) / "top.csv"
    >>> _ = f.write_text("theta1_rad\\n")
    >>> check_outputs({"--out": f}, {"CSV": f})  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    trusbot.errors.OutputFileError: ...: --out is the input CSV; a command never overwrites ...
    """
    given_out = [(label, path) for label, path in outputs.items() if path is not None]
    given_in = [(label, path) for label, path in inputs.items() if path is not None]
    for label, path in (*given_out, *given_in):
        if str(path) == "":  # Path("") is ".": refuse, rather than read the folder or use a default
            raise DataFileError("''", f"{label}: an empty path names no file")
    held = [(f"{label} ({path})", path) for label, paths in contents.items() for path in paths]
    for label, path in (*given_out, *held):
        for in_label, in_path in given_in:
            if same_file(path, in_path):
                via = "" if os.path.abspath(path) == os.path.abspath(in_path) else \
                    f" ({in_path}, through a link)"
                raise OutputFileError(path, f"{label} is the input {in_label}{via}; a command never "
                                      "overwrites its own input: write to another file")
    for i, (label, path) in enumerate((*given_out, *held)):
        for other_label, other in given_out[:i]:
            if same_file(path, other):
                raise OutputFileError(path, f"{label} and {other_label} name the same file")
    for label, path in given_out:
        check_output(path, label=label, suffixes=suffixes.get(label))
