"""An OpenIGTLink tracker client: TRANSFORM (or POSITION) messages, as PLUS Server sends them.

:class:`IgtlTracker` connects to ``igtl://HOST:PORT``, reads every message on a
background thread with :func:`trusbot.igtl.messages.read_message` (header, body
size and CRC-64 checked), and keeps the readings of the devices it was told
about: one device name per tool role (``top`` → ``TopStageToTracker`` ...). A
reading is the translation of the device's transform, in the tracker's frame,
mapped into the robot's frame by ``base_from_tracker`` (a 4×4 rigid registration
in mm, :func:`trusbot.trackers.registration.read_registration`).

A reading is *fresh* when it was *acquired* after :meth:`IgtlTracker.sample` was
called, not merely read after it: a tracker's frames reach us late (its pipeline, the
network, our reader thread behind under load), so a frame taken while the robot was
still moving can arrive after the move has ended. The acquisition time is the message
header's timestamp (:class:`SenderClock`): on a stream from this machine (loopback) the
sender's clock is ours and the timestamp is taken as it is; from another machine it is
put on our clock by the smallest delay seen lately (``clock_synchronised=True`` when the
two clocks are synchronised). A message without a timestamp counts from its arrival.

A reading is *stale* — never returned — when no new message of the device arrives
in time (the tool is out of view and the server stopped sending it), or when the
message is flagged invalid (header v2 metadata ``...Status`` other than ``OK``,
as PLUS sends for a missing tool).
"""

from __future__ import annotations

import math
import re
import socket
import threading
import time
from collections import deque

import numpy as np

from ..errors import ConfigError, TrackerError
from ..igtl.messages import FramingError, MessageError, read_message, reading_is_valid
from .registration import rigid_problem

__all__ = ["IgtlTracker", "DEFAULT_DEVICES", "parse_igtl_url", "SenderClock", "CLOCK_WINDOW_S"]

#: Device names of the tool roles, PLUS-style (``<Tool>ToTracker``); ``trusbot sim`` sends these.
DEFAULT_DEVICES = {"top": "TopStageToTracker", "bottom": "BottomStageToTracker",
                   "ins": "NeedleBaseToTracker", "tip": "NeedleTipToTracker"}


#: How far back the smallest delay of the sender's clock is looked for, s: long enough to hold
#: messages that were not delayed (our reader behind under load for a while), short enough
#: that two clocks drifting apart (1e-4 s/s) move by no more than a millisecond.
CLOCK_WINDOW_S = 10.0


class SenderClock:
    """When a message's data was acquired, on our monotonic clock, from its header timestamp.

    ``synchronised``: the sender's clock is our wall clock (the same machine, or both
    synchronised), and the timestamp is that time. Otherwise ``arrival − stamp`` is, for each
    message, the offset of the two clocks plus that message's delay (≥ 0); its minimum over
    the last ``window_s`` seconds is the offset plus the smallest delay, so ``stamp + minimum``
    lies at or after the true acquisition, by that smallest delay: the varying part of the
    delay (the network, our reader behind under load) is removed, a constant pipeline delay
    cannot be told from the offset and stays. Never later than the arrival.

    Parameters
    ----------
    synchronised : bool
        The sender stamps with our wall clock (``time.time``).
    window_s : float
        Sliding window of the minimum delay, s.
    """

    def __init__(self, *, synchronised: bool, window_s: float = CLOCK_WINDOW_S) -> None:
        self.synchronised = bool(synchronised)
        self.window_s = float(window_s)
        self._low: deque[tuple[float, float]] = deque()  # (arrival, offset), offsets increasing

    def acquired(self, stamp_s: float, arrival_s: float, *, wall_minus_monotonic_s: float | None = None) -> float:
        """When a message stamped ``stamp_s`` (sender, s since 1970) and read at ``arrival_s`` (our
        ``time.monotonic``, s) was acquired, on our monotonic clock, s; its arrival when it carries
        no timestamp (0 or not finite). ``wall_minus_monotonic_s``: ``time.time() −
        time.monotonic()`` (default: now)."""
        if not (math.isfinite(stamp_s) and stamp_s > 0):
            return arrival_s
        if self.synchronised:
            shift = time.time() - time.monotonic() if wall_minus_monotonic_s is None else wall_minus_monotonic_s
            return min(stamp_s - shift, arrival_s)
        offset = arrival_s - stamp_s
        low = self._low
        while low and low[-1][1] >= offset:  # a smaller delay makes the larger ones before it moot
            low.pop()
        low.append((arrival_s, offset))
        while low[0][0] < arrival_s - self.window_s:
            low.popleft()
        return min(stamp_s + low[0][1], arrival_s)


def parse_igtl_url(url: str) -> tuple[str, int]:
    """``igtl://HOST:PORT`` as (host, port).

    >>> parse_igtl_url("igtl://127.0.0.1:18944")
    ('127.0.0.1', 18944)
    """
    m = re.fullmatch(r"igtl://([^:/]+):(\d+)", url.strip()) if isinstance(url, str) else None
    if m is None or not 1 <= int(m.group(2)) <= 65535:
        raise ConfigError(f"tracker address {url!r} is not igtl://HOST:PORT (PLUS Server: port 18944)")
    return m.group(1), int(m.group(2))


class IgtlTracker:
    """Tool readings from an OpenIGTLink stream.

    Parameters
    ----------
    url : str
        ``igtl://HOST:PORT``.
    devices : dict of str to str, optional
        Device name per tool role (default :data:`DEFAULT_DEVICES`).
    base_from_tracker : ndarray, shape (4, 4), optional
        Registration of the tracker frame into the robot's frame, mm (default identity).
    connect_timeout_s : float
    clock_synchronised : bool, optional
        The sender's timestamps are on our wall clock (default: when the stream comes from this
        machine, a loopback address); see :class:`SenderClock`.
    """

    def __init__(self, url: str, *, devices: dict[str, str] | None = None,
                 base_from_tracker: np.ndarray | None = None, connect_timeout_s: float = 3.0,
                 clock_synchronised: bool | None = None) -> None:
        self.url = url
        host, port = parse_igtl_url(url)
        self.devices = dict(DEFAULT_DEVICES if devices is None else devices)
        self._roles = {d: r for r, d in self.devices.items()}
        self.base_from_tracker = np.eye(4) if base_from_tracker is None else np.asarray(base_from_tracker, float)
        problem = rigid_problem(self.base_from_tracker, "the tracker's registration base_from_tracker")
        if problem is not None:  # it maps every reading: checked before the stream is opened
            raise ConfigError(problem)
        try:
            self._sock = socket.create_connection((host, port), timeout=connect_timeout_s)
        except OSError as exc:
            raise TrackerError(f"cannot connect to the tracker stream {url}: {exc.strerror or exc}") from None
        self._sock.settimeout(0.2)
        self._cond = threading.Condition()
        self._readings: dict[str, list[tuple[float, np.ndarray]]] = {r: [] for r in self.devices}
        self._invalid: dict[str, float] = {}
        if clock_synchronised is None:
            clock_synchronised = host == "localhost" or host.startswith("127.") or host == "::1"
        self._clock = SenderClock(synchronised=clock_synchronised)
        self._lost: str | None = None
        self._closed = threading.Event()
        self.dropped = 0
        self._reader = threading.Thread(target=self._read_loop, daemon=True, name=f"igtl-tracker-{url}")
        self._reader.start()

    def _read_loop(self) -> None:
        while not self._closed.is_set():
            try:
                message = read_message(self._sock)
            except TimeoutError:
                continue
            except MessageError:
                self.dropped += 1
                continue
            except (FramingError, ConnectionError, OSError) as exc:
                with self._cond:
                    self._lost = f"tracker stream {self.url} lost: {exc}"
                    self._cond.notify_all()
                return
            role = self._roles.get(message.device_name)
            if role is None:
                continue
            point = self._point(message)
            acquired = self._clock.acquired(float(getattr(message, "timestamp", 0.0) or 0.0), time.monotonic())
            with self._cond:
                if point is None:
                    self._invalid[role] = acquired
                else:
                    buf = self._readings[role]
                    buf.append((acquired, point))
                    del buf[:-1000]
                self._cond.notify_all()

    def _point(self, message) -> np.ndarray | None:
        """The tool's position in the robot frame, or None if the message says it is invalid."""
        if not reading_is_valid(message):
            return None
        if message.message_type == "TRANSFORM":
            p = np.asarray(message.matrix, float)[:3, 3]
        elif message.message_type == "POSITION":
            p = np.asarray(message.positions, float).reshape(-1)[:3]
        else:
            return None
        T = self.base_from_tracker
        return T[:3, :3] @ p + T[:3, 3]

    def sample(self, tool: str, n: int, *, timeout_s: float = 1.0) -> np.ndarray:
        """``n`` readings of ``tool`` acquired after this call (see the module's notes), mm (n, 3).

        Raises
        ------
        TrackerError
            Fewer than ``n`` fresh readings within ``timeout_s`` (the tool out of view, or
            flagged invalid), or the stream lost.
        """
        if tool not in self.devices:
            raise ConfigError(f"no device name for tool {tool!r}: the tracker knows "
                              f"{', '.join(f'{r}={d}' for r, d in self.devices.items())}")
        start = time.monotonic()
        deadline = start + timeout_s
        with self._cond:
            while True:
                if self._lost is not None:
                    raise TrackerError(self._lost)
                fresh = [p for t, p in self._readings[tool] if t >= start]
                if len(fresh) >= n:
                    return np.stack(fresh[:n])
                left = deadline - time.monotonic()
                if left <= 0:
                    why = ("flagged invalid by the tracker" if self._invalid.get(tool, 0.0) >= start
                           else "no new message")
                    raise TrackerError(
                        f"tool {tool!r} (device {self.devices[tool]}) is out of view: {len(fresh)} of {n} "
                        f"readings in {timeout_s:.2f} s ({why}); stale readings are not recorded")
                self._cond.wait(left)

    def close(self) -> None:
        self._closed.set()
        try:
            self._sock.close()
        except OSError:
            pass
        self._reader.join(timeout=1.0)

    def __enter__(self) -> IgtlTracker:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
