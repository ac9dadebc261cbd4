"""Robot drivers: the TwinCAT ADS driver and the PLC interface it speaks.

:mod:`trusbot.drivers.ads` needs the ``hardware`` extra (pyads) and is imported on use.
"""

from .plc_interface import GVL, VARIABLES, Command, PlcError

__all__ = ["GVL", "VARIABLES", "Command", "PlcError", "open_robot"]


def open_robot(url: str, **options):
    """A driver for ``url``: ``twin`` (an in-process :class:`~trusbot.twin.VirtualRobot`) or
    ``ads://AMS_NET_ID:AMS_PORT@HOST[:TCP_PORT]`` (:class:`~trusbot.drivers.ads.AdsRobot`).

    ``options`` go to the driver's constructor.
    """
    from ..errors import ConfigError
    if url == "twin":
        from ..twin.robot import VirtualRobot
        return VirtualRobot(**options)
    if url.startswith("ads://"):
        from .ads import AdsRobot
        return AdsRobot(url, **options)
    raise ConfigError(f"robot {url!r}: expected 'twin' or ads://AMS_NET_ID:AMS_PORT@HOST[:TCP_PORT]")
