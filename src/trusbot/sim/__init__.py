"""The twin behind the real protocols: its robot as a TwinCAT PLC over ADS, its tracker as
an OpenIGTLink stream (``trusbot sim``). Loopback only."""

from .plc import DEFAULT_NET_ID, FAULTS, SimulatedPlc

__all__ = ["SimulatedPlc", "FAULTS", "DEFAULT_NET_ID"]
