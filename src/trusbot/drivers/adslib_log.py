"""The ADS library's own log lines, taken into trusbot's logger (``trusbot.ads.library``).

pyads' AdsLib (C++) writes lines such as ``2026-12-19T23:03:12+0000 Warning: Socket(): connect
failed`` or ``Error: write frame failed with error: Broken pipe`` to the process's standard
error (file descriptor 2), from the calling thread and from its own receive threads. They are
details of failures the driver reports itself, with their ADS codes, so they must not reach
the user's terminal, nor a test's output, unless asked (``-v``).

:func:`route_library_log` (called by the command line before it opens an ``ads://`` robot)
gives descriptor 2 to a pipe and Python's :data:`sys.stderr` a duplicate of the old descriptor 2:
Python's own writes (messages, log handlers, tracebacks) go where they went, unchanged; what C
code writes reaches a reader thread, which logs each library line at INFO (its Warning and Error
lines; Info and Verbose at DEBUG) and passes any other bytes on to the old standard error
untouched. At exit the descriptor is given back and the pipe drained.

Where the routing is not set up (a library user, a test process whose standard error is captured,
another platform), :func:`library_log_level` keeps the library silent unless the
``trusbot.ads`` logger is enabled at INFO, as before.
"""

from __future__ import annotations

import atexit
import io
import logging
import os
import re
import sys
import threading

__all__ = ["route_library_log", "sync_library_log", "library_log_routed", "library_log_level",
           "parse_library_line", "LIBRARY_LOGGER"]

#: The logger the library's lines go to (a child of the driver's ``trusbot.ads``).
LIBRARY_LOGGER = "trusbot.ads.library"

log = logging.getLogger(LIBRARY_LOGGER)

# AdsLib's Logger::Log: "<ISO time with zone> <Category>: <message>"
_LINE = re.compile(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d[+-]\d{4} (Verbose|Info|Warning|Error): (.*)")
_LEVEL = {"Verbose": logging.DEBUG, "Info": logging.DEBUG, "Warning": logging.INFO, "Error": logging.INFO}
# AdsLib's own threshold (Logger::logLevel): 0 verbose, 1 info, 2 warning, 3 error, 4 none
_LIB_INFO, _LIB_NONE = 1, 4

_SYNC = b"\0trusbot-adslib-log-sync "  # a marker no library writes: the reader's barrier
_lock = threading.Lock()
_routing: _Routing | None = None


def parse_library_line(line: str) -> tuple[int, str] | None:
    """The logging level and text of one AdsLib log line; None for any other line.

    Parameters
    ----------
    line : str
        One line as written to standard error (its newline may follow).

    Returns
    -------
    tuple of (int, str) or None
        The :mod:`logging` level (INFO for the library's Warning and Error, DEBUG for Info and
        Verbose) and the text with its category, without the library's time stamp.

    >>> parse_library_line("2026-12-19T23:03:12+0000 Warning: Socket(): connect failed")
    (20, 'Warning: Socket(): connect failed')
    >>> parse_library_line("a line of someone else") is None
    True
    """
    m = _LINE.fullmatch(line.rstrip("\r\n"))
    if m is None:
        return None
    return _LEVEL[m.group(1)], f"{m.group(1)}: {m.group(2)}"


def _set_library_threshold(value: int) -> bool:
    """Set AdsLib's own log threshold; False where this AdsLib build does not expose it."""
    try:
        import ctypes

        from pyads import pyads_ex
        ctypes.c_size_t.in_dll(pyads_ex._adsDLL, "_ZN6Logger8logLevelE").value = value
        return True
    except (ImportError, AttributeError, ValueError, OSError):
        return False


def library_log_routed() -> bool:
    """Whether this process routes the library's lines into :data:`LIBRARY_LOGGER`.

    Returns
    -------
    bool
        True once :func:`route_library_log` has set the routing up.
    """
    return _routing is not None


def library_log_level(driver_log: logging.Logger) -> None:
    """Let the library speak when its lines are routed (or ``driver_log`` is enabled at INFO,
    where they go to standard error as the library writes them); silence it otherwise.

    Parameters
    ----------
    driver_log : logging.Logger
        The driver's logger (``trusbot.ads``).

    Returns
    -------
    None
    """
    speak = library_log_routed() or driver_log.isEnabledFor(logging.INFO)
    _set_library_threshold(_LIB_INFO if speak else _LIB_NONE)


class _Routing:
    """Descriptor 2 on a pipe read by a thread; Python's stderr on the old descriptor 2."""

    def __init__(self) -> None:
        old = sys.stderr
        old.flush()
        self.real_fd = os.dup(2)
        read_fd, write_fd = os.pipe()
        # buffered to the line, as Python's own stderr: a line written in pieces (print's text,
        # then its newline) leaves in one write, not split by another thread's line
        self.python_stderr = io.TextIOWrapper(io.BufferedWriter(io.FileIO(self.real_fd, "w", closefd=False)),
                                              encoding=getattr(old, "encoding", None) or "utf-8",
                                              errors="backslashreplace", line_buffering=True)
        os.dup2(write_fd, 2)
        os.close(write_fd)
        sys.stderr = self.python_stderr
        for logger in [logging.getLogger(), *logging.Logger.manager.loggerDict.values()]:
            for h in getattr(logger, "handlers", ()):
                if isinstance(h, logging.StreamHandler) and h.stream is old:
                    h.setStream(self.python_stderr)
        self._sync_lock = threading.Lock()
        self._synced = threading.Condition()
        self._sent = self._seen = 0
        self._reader = threading.Thread(target=self._read, args=(read_fd,), daemon=True,
                                        name="adslib-log")
        self._reader.start()

    def _read(self, fd: int) -> None:
        pending = b""
        with open(fd, "rb", buffering=0) as pipe:
            while True:
                chunk = pipe.read(65536)
                if not chunk:
                    break
                pending += chunk
                *lines, pending = pending.split(b"\n")
                for raw in lines:
                    self._line(raw + b"\n")
        if pending:
            self._line(pending)

    def _line(self, raw: bytes) -> None:
        if raw.startswith(_SYNC):
            with self._synced:
                self._seen = max(self._seen, int(raw[len(_SYNC):]))
                self._synced.notify_all()
            return
        parsed = parse_library_line(raw.decode("utf-8", "backslashreplace"))
        if parsed is None:  # not the library's: another C library's, passed on as written
            os.write(self.real_fd, raw)
        else:
            log.log(*parsed)

    def sync(self, timeout_s: float) -> bool:
        """Wait until every line written to descriptor 2 before this call has been handled."""
        with self._sync_lock:
            self._sent += 1
            n = self._sent
            os.write(2, _SYNC + b"%d\n" % n)  # the pipe keeps order: seen after all before it
        with self._synced:
            return self._synced.wait_for(lambda: self._seen >= n, timeout_s)

    def close(self) -> None:
        """Give descriptor 2 back (the library silenced first) and drain the pipe."""
        _set_library_threshold(_LIB_NONE)  # its static destructors may still speak at exit
        try:
            sys.stderr.flush()
        except (OSError, ValueError):
            pass
        os.dup2(self.real_fd, 2)  # the pipe's last writer gone: the reader sees its end
        self._reader.join(timeout=2.0)


def sync_library_log(timeout_s: float = 1.0) -> bool:
    """Wait until the library's lines written so far are logged (before log handlers are removed).

    Parameters
    ----------
    timeout_s : float
        Longest wait, s.

    Returns
    -------
    bool
        True when they are (or nothing is routed); False after ``timeout_s``.
    """
    routing = _routing
    return True if routing is None else routing.sync(timeout_s)


def route_library_log() -> bool:
    """Route the ADS library's lines into :data:`LIBRARY_LOGGER` for the rest of this process.

    For a command-line process: its standard error must be the process's descriptor 2
    (``sys.stderr.fileno() == 2``; not so under a test's capture, which is then left alone).
    Idempotent.

    Returns
    -------
    bool
        Whether the lines are routed (False: the library stays silent unless INFO is enabled).
    """
    global _routing
    with _lock:
        if _routing is not None:
            return True
        try:
            if sys.stderr is None or sys.stderr.fileno() != 2:
                return False
        except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation is an OSError
            return False
        if not _set_library_threshold(_LIB_NONE):
            return False  # another AdsLib build (Windows' TcAdsDll): nothing to route
        try:
            _routing = _Routing()
        except OSError:
            return False
        atexit.register(_routing.close)
        _set_library_threshold(_LIB_INFO)
        return True
