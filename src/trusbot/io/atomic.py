"""Atomic file writes: the file appears whole or not at all.

Every output of trusbot (CSV, JSON, HTML, figures) is written to a temporary file
in the destination's folder, flushed to disk, given its final permissions and
then renamed over the destination (``os.replace``, atomic on POSIX). A reader,
or a crash at any moment (even SIGKILL), sees the old file or the new one, never
a truncated one; at worst a hidden ``.NAME.XXXXXXXX.tmp`` is left behind by a
SIGKILL. The temporary file is removed on every other failure path, including
KeyboardInterrupt.

Permissions follow what a plain ``open(path, "w")`` would give: a new file gets
``0o666`` less the process umask; a replaced file keeps its mode, and its group
(and owner, when running as root) where the operating system allows. A
symbolic link as destination is written through: its target is replaced, the
link stays a link.
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from pathlib import Path
from typing import BinaryIO, Iterator

from ..errors import OutputFileError
from .reading import file_kind

__all__ = ["write_text_atomic", "write_bytes_atomic", "atomic_writer", "move_into_place",
           "resolve_output", "new_file_mode"]


def new_file_mode() -> int:
    """Permission bits a newly created file gets: ``0o666`` less the process umask.

    Read from ``/proc/self/status`` where it exists (Linux), otherwise by setting and
    restoring the umask.
    """
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return 0o666 & ~int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def resolve_output(path: str | Path) -> Path:
    """The file a write to ``path`` replaces: symbolic links followed, folder checked.

    Raises
    ------
    OutputFileError
        The folder does not exist or is not a folder, ``path`` names a folder, or it
        names something other than a regular file (a device, a FIFO, a socket):
        replacing ``/dev/null`` or a FIFO by a regular file is never what was meant.
    """
    shown = Path(path)
    if str(shown) == "":
        raise OutputFileError(shown, "an empty path is not a file name")
    target = Path(os.path.realpath(shown))
    folder = target.parent
    if not folder.exists():
        raise OutputFileError(shown, f"folder {_shown_folder(shown, target)} does not exist")
    if not folder.is_dir():
        raise OutputFileError(shown, f"{_shown_folder(shown, target)} is not a folder")
    try:
        st = os.stat(target)
    except FileNotFoundError:
        return target
    except OSError as exc:
        raise OutputFileError(shown, f"cannot write: {exc.strerror or exc}") from None
    if stat.S_ISDIR(st.st_mode):
        raise OutputFileError(shown, "is a folder; give a file name")
    if not stat.S_ISREG(st.st_mode):
        raise OutputFileError(shown, f"is {file_kind(st.st_mode)}, not a regular file; "
                              "outputs are written to regular files only")
    return target


def _shown_folder(shown: Path, target: Path) -> str:
    if shown.is_symlink():
        return f"{target.parent} (where the link {shown} points)"
    return str(shown.parent) if str(shown.parent) else "."


@contextlib.contextmanager
def atomic_writer(path: str | Path) -> Iterator[BinaryIO]:
    """Context manager giving a binary file whose contents replace ``path`` on success.

    >>> import tempfile, pathlib
    >>> folder = pathlib.Path(tempfile.mkdtemp())
    >>> with atomic_writer(folder / "a.txt") as handle:
    ...     _ = handle.write(b"whole or nothing")
    >>> (folder / "a.txt").read_bytes()
    b'whole or nothing'

    If the block raises (anything, KeyboardInterrupt included), ``path`` is left as
    it was and the temporary file is removed.

    Raises
    ------
    OutputFileError
        As :func:`resolve_output`, or the folder is not writable, or the disk is full.
    """
    shown = Path(path)
    target = resolve_output(shown)
    try:
        old = os.stat(target)
    except FileNotFoundError:
        old = None
    except OSError as exc:
        raise OutputFileError(shown, f"cannot write: {exc.strerror or exc}") from None
    tmp: str | None = None
    try:
        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
        except OSError as exc:
            raise OutputFileError(shown, f"cannot write in folder {target.parent}: "
                                  f"{exc.strerror or exc}") from None
        with os.fdopen(fd, "wb") as handle:
            _set_permissions(handle.fileno(), old)
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, target)
        tmp = None
        _fsync_folder(target.parent)
    except OSError as exc:
        raise OutputFileError(shown, f"cannot write: {exc.strerror or exc}") from None
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


def _set_permissions(fd: int, old: os.stat_result | None) -> None:
    """Give the temporary file the mode (and owner) the destination should end with."""
    if old is None:
        os.fchmod(fd, new_file_mode())
        return
    # Owner only as root; the group where we belong to it. Failing that, the file
    # keeps ours (as a plain rewrite by another user would).
    for uid, gid in ((old.st_uid if os.geteuid() == 0 else -1, old.st_gid), (-1, old.st_gid)):
        try:
            os.fchown(fd, uid, gid)
            break
        except OSError:
            continue
    os.fchmod(fd, stat.S_IMODE(old.st_mode))


def move_into_place(source: str | Path, path: str | Path) -> None:
    """Rename the finished file ``source`` over ``path`` (same file system), atomically.

    ``path`` is treated as by :func:`atomic_writer`: a link is written through, and a
    replaced file's mode (and group) is kept; a new file gets the umask's mode.

    Raises
    ------
    OutputFileError
        As :func:`resolve_output`, or the rename fails.
    """
    shown = Path(path)
    target = resolve_output(shown)
    try:
        try:
            old = os.stat(target)
        except FileNotFoundError:
            old = None
        fd = os.open(source, os.O_RDONLY)
        try:
            _set_permissions(fd, old)
        finally:
            os.close(fd)
        os.replace(source, target)
    except OSError as exc:
        raise OutputFileError(shown, f"cannot write: {exc.strerror or exc}") from None
    _fsync_folder(target.parent)


def _fsync_folder(folder: Path) -> None:
    """Make the rename durable (best effort: not every file system allows it)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_writer`)."""
    with atomic_writer(path) as handle:
        handle.write(data)


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write UTF-8 ``text`` atomically (see :func:`atomic_writer`)."""
    write_bytes_atomic(path, text.encode("utf-8"))
