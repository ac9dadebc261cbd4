"""Robot drivers: the interface every robot implements (:mod:`.robot_driver`), the TwinCAT ADS
driver and the PLC interface it speaks.

:mod:`trusbot.drivers.ads` needs the ``hardware`` extra (pyads) and is imported on use.
"""

from .plc_interface import GVL, VARIABLES, Command, PlcError

__all__ = ["GVL", "VARIABLES", "Command", "PlcError"]
