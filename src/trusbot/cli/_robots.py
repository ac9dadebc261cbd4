"""Robots and trackers by URL, for the commands that drive a robot (``serve``, ``collect``)."""

from __future__ import annotations

from ..errors import ConfigError

__all__ = ["open_robot", "open_tracker"]


def open_robot(url: str, **options):
    """A driver for ``url``: ``twin`` (an in-process :class:`~trusbot.twin.VirtualRobot`) or
    ``ads://AMS_NET_ID:AMS_PORT@HOST[:TCP_PORT]`` (:class:`~trusbot.drivers.ads.AdsRobot`).

    ``options`` go to the driver's constructor.
    """
    if url == "twin":
        from ..twin.robot import VirtualRobot
        return VirtualRobot(**options)
    if url.startswith("ads://"):
        from ..drivers.ads import AdsRobot
        from ..drivers.adslib_log import route_library_log
        route_library_log()  # the ADS library's lines into our logger, never raw on stderr
        return AdsRobot(url, **options)
    raise ConfigError(f"robot {url!r}: expected 'twin' or ads://AMS_NET_ID:AMS_PORT@HOST[:TCP_PORT]")


def open_tracker(url: str, *, robot=None, **options):
    """``twin`` (needs the in-process twin ``robot``) or ``igtl://HOST:PORT``."""
    if url == "twin":
        from ..twin.robot import VirtualRobot
        if not isinstance(robot, VirtualRobot):
            raise ConfigError("--tracker twin measures the in-process twin only: use --robot twin, "
                              "or an igtl:// tracker stream (trusbot sim serves one) with an ads:// robot")
        from ..trackers.twin import TwinTracker
        return TwinTracker(robot)
    if url.startswith("igtl://"):
        from ..trackers.igtl import IgtlTracker
        return IgtlTracker(url, **options)
    raise ConfigError(f"tracker {url!r}: expected 'twin' or igtl://HOST:PORT")
