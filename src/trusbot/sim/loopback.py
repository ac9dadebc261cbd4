"""A stream served on loopback: clients connect, and each gets the same bytes ``rate_hz`` times a second.

The one home of the accept and send loops of the twin's OpenIGTLink streams
(:class:`~trusbot.sim.tracker_stream.TrackerStream`, :class:`~trusbot.sim.image_stream.ImageStream`):
a subclass gives :meth:`LoopbackStream._payload`, the bytes of one period.
"""

from __future__ import annotations

import math
import select
import socket
import threading
import time
from collections import deque
from typing import Self

from ..errors import ConfigError

__all__ = ["LoopbackStream"]


class LoopbackStream:
    """Listen on 127.0.0.1:``port`` (0: a free one) and send :meth:`_payload` to every client each period.

    A client that leaves or stops reading (a send that fails or times out after ``send_timeout_s``)
    is dropped. With ``latency_s`` > 0 each period's payload is sent that long after it was made
    (s, in [0, 10]), as a real device's pipeline and network delay its frames.
    """

    def __init__(self, *, port: int, rate_hz: float, name: str, send_timeout_s: float = 1.0,
                 latency_s: float = 0.0) -> None:
        if not (math.isfinite(latency_s) and 0 <= latency_s <= 10):
            raise ConfigError(f"latency_s = {latency_s} must lie in [0, 10] s")
        self.latency_s = float(latency_s)
        self.rate_hz = float(rate_hz)
        self._send_timeout_s = send_timeout_s
        self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._server.bind(("127.0.0.1", port))
        self._server.listen(4)
        self.port = self._server.getsockname()[1]
        self._clients: list[socket.socket] = []
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._accept_loop, daemon=True, name=f"{name}-accept"),
                         threading.Thread(target=self._send_loop, daemon=True, name=f"{name}-send")]
        self.sent = 0

    @property
    def url(self) -> str:
        return f"igtl://127.0.0.1:{self.port}"

    def _payload(self) -> bytes:
        raise NotImplementedError

    def start(self) -> Self:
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

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._server], [], [], 0.1)
                if ready:
                    sock, _ = self._server.accept()
                    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    sock.settimeout(self._send_timeout_s)
                    self._clients.append(sock)
            except (OSError, ValueError):
                return

    def _send_loop(self) -> None:
        period = 1.0 / self.rate_hz
        queue: deque[tuple[float, bytes]] = deque()  # (when to send, payload), made in this order
        while not self._stop.wait(period):
            if not self._clients:
                queue.clear()
                continue
            queue.append((time.monotonic() + self.latency_s, self._payload()))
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
