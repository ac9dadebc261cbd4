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

import time
from contextlib import nullcontext

import numpy as np

from ..errors import ConfigError
from ..igtl.messages import pack, transform_message
from ..trackers.igtl import DEFAULT_DEVICES
from ..trackers.twin import true_tool_points
from .loopback import LoopbackStream
from ..twin.robot import VirtualRobot

__all__ = ["TrackerStream"]


class TrackerStream(LoopbackStream):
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
        super().__init__(port=port, rate_hz=rate_hz, name="igtl-stream", latency_s=latency_s)
        self.robot = robot
        self.lock = lock if lock is not None else nullcontext()
        self.devices = dict(DEFAULT_DEVICES if devices is None else devices)
        self.hidden: dict[str, bool] = {}  # role -> flag_invalid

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

    def _payload(self) -> bytes:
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
            out += pack(transform_message(self.devices[role], T, timestamp=taken, valid=not self.hidden.get(role)))
        return out
