"""The twin's tracker as an OpenIGTLink stream, as PLUS Server sends a tracker's tools.

:class:`TrackerStream` listens on loopback; to each client it sends, ``rate_hz``
times a second, one TRANSFORM per tool (``TopStageToTracker`` ...; see
:data:`trusbot.trackers.igtl.DEFAULT_DEVICES`): identity rotation, the marker's
position in the tracker frame (the twin tracker's noisy reading, ``tracker_from_base``
applied), mm. A hidden tool (:meth:`TrackerStream.hide`, the marker out of view) is
not sent, or, with ``flag_invalid``, sent as PLUS does for a missing tool: header v2
with metadata ``<device>TransformStatus = INVALID``. Each message carries the time its
frame was taken (header timestamp, s since 1970); with ``latency_s`` a frame is sent that
long after it was taken, as a real tracker's pipeline and network delay it.
"""

from __future__ import annotations

import math
import select
import socket
import threading
import time
from collections import deque
from contextlib import nullcontext

import numpy as np
import pyigtl

from ..errors import ConfigError
from ..igtl.messages import pack
from ..trackers.igtl import DEFAULT_DEVICES
from .twin_tracker import true_tool_points
from ..twin.robot import VirtualRobot

__all__ = ["TrackerStream"]


class TrackerStream:
    """Serve a twin's tool markers as OpenIGTLink TRANSFORM messages.

    Parameters
    ----------
    robot : VirtualRobot
    lock : threading.Lock-like, optional
        Held while the twin is read (the PLC task moves it from its own thread).
    port : int
        TCP port on 127.0.0.1 (0: a free one; see :attr:`port`).
    rate_hz : float
        Messages per tool and second.
    devices : dict, optional
        Device name per tool role.
    latency_s : float
        Delay between taking a frame and sending it, s (0: at once).
    """

    def __init__(self, robot: VirtualRobot, *, lock=None, port: int = 0, rate_hz: float = 50.0,
                 devices: dict[str, str] | None = None, latency_s: float = 0.0) -> None:
        if not 0 < rate_hz <= 1000:
            raise ConfigError(f"rate_hz = {rate_hz} must lie in (0, 1000]")
        if not (math.isfinite(latency_s) and 0 <= latency_s <= 10):
            raise ConfigError(f"latency_s = {latency_s} must lie in [0, 10] s")
        self.latency_s = float(latency_s)
        self.robot = robot
        self.lock = lock if lock is not None else nullcontext()
        self.rate_hz = float(rate_hz)
        self.devices = dict(DEFAULT_DEVICES if devices is None else devices)
        self.hidden: dict[str, bool] = {}  # role -> flag_invalid
        self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._server.bind(("127.0.0.1", port))
        self._server.listen(4)
        self.port = self._server.getsockname()[1]
        self._clients: list[socket.socket] = []
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._accept_loop, daemon=True, name="igtl-stream-accept"),
                         threading.Thread(target=self._send_loop, daemon=True, name="igtl-stream-send")]
        self.sent = 0

    @property
    def url(self) -> str:
        return f"igtl://127.0.0.1:{self.port}"

    def start(self) -> TrackerStream:
        for t in self._threads:
            t.start()
        return self

    def close(self) -> None:
        self._stop.set()
        try:
            self._server.close()
        except OSError:
            pass
        for t in self._threads:
            t.join(timeout=2.0)
        for c in self._clients:
            c.close()

    def __enter__(self) -> TrackerStream:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def hide(self, tool: str, *, flag_invalid: bool = False) -> None:
        """The marker of ``tool`` goes out of view (not sent, or sent flagged invalid)."""
        if tool not in self.devices:
            raise ConfigError(f"unknown tool {tool!r}: one of {', '.join(self.devices)}")
        self.hidden[tool] = flag_invalid

    def show(self, tool: str | None = None) -> None:
        """The marker of ``tool`` (all: None) is in view again."""
        if tool is None:
            self.hidden.clear()
        else:
            self.hidden.pop(tool, None)

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._server], [], [], 0.1)
                if ready:
                    sock, _ = self._server.accept()
                    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    sock.settimeout(1.0)
                    self._clients.append(sock)
            except (OSError, ValueError):
                return

    def _frame(self) -> bytes:
        with self.lock:
            points = true_tool_points(self.robot)
            roles = [r for r in self.devices if not (r in self.hidden and not self.hidden[r])]
            measured = (self.robot.tracker.measure(np.stack([points[r] for r in roles])) if roles
                        else np.empty((0, 3)))
            taken = time.time()  # the header's timestamp: when the frame was taken
        out = b""
        for role, p in zip(roles, measured):
            T = np.eye(4)
            T[:3, 3] = p
            m = pyigtl.TransformMessage(T, timestamp=taken, device_name=self.devices[role])
            if self.hidden.get(role):
                m.header_version = 2
                m.metadata = {f"{self.devices[role]}TransformStatus": "INVALID"}
            out += pack(m)
        return out

    def _send_loop(self) -> None:
        period = 1.0 / self.rate_hz
        queue: deque[tuple[float, bytes]] = deque()  # (when to send, frame), taken in order
        while not self._stop.wait(period):
            if not self._clients:
                queue.clear()
                continue
            queue.append((time.monotonic() + self.latency_s, self._frame()))
            while queue and queue[0][0] <= time.monotonic():
                self._send(queue.popleft()[1])

    def _send(self, data: bytes) -> None:
        for c in list(self._clients):
            try:
                c.sendall(data)
                self.sent += 1
            except OSError:  # the client left or stopped reading
                self._clients.remove(c)
                c.close()
