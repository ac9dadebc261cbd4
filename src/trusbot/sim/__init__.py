"""The twin behind the real protocols: its robot as a TwinCAT PLC over ADS, its tracker as
an OpenIGTLink stream (``trusbot sim``). Loopback only."""

from .plc import DEFAULT_NET_ID, FAULTS, SimulatedPlc
from .server import ALL_FAULTS, PLCS, Injection, SimServer, make_plc, parse_injection

__all__ = ["SimulatedPlc", "SimServer", "Injection", "parse_injection", "FAULTS", "ALL_FAULTS", "DEFAULT_NET_ID",
           "PLCS", "make_plc"]
