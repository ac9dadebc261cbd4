"""A raw ADS writer for tests: the interface's variables written as any ADS client could, with
none of the driver's checks (no check_move, no homing rule, no watchdog): what the PLC's own
line of defence must stand up to."""

from __future__ import annotations

import time

import pyads

from trusbot.drivers.ads import parse_ads_url
from trusbot.drivers.plc_interface import AXES, Command, name

_TYPES = {"aTargetPos": pyads.PLCTYPE_LREAL * AXES, "aActualPos": pyads.PLCTYPE_LREAL * AXES,
          "aResolution": pyads.PLCTYPE_LREAL * AXES, "aHomed": pyads.PLCTYPE_BOOL * AXES,
          "fExpectedDurationS": pyads.PLCTYPE_LREAL}

#: What a state trace holds of the PLC after each step.
TRACE = ("nAckId", "bBusy", "bDone", "bError", "nErrorId", "bMoving", "aHomed", "bEStopLatched", "nDriveFault",
         "aActualPos")


def _type(short):
    if short in _TYPES:
        return _TYPES[short]
    return pyads.PLCTYPE_BOOL if short.startswith("b") else pyads.PLCTYPE_UDINT


class RawAds:
    """One ADS connection to ``url`` writing and reading ``GVL_Trusbot`` directly."""

    def __init__(self, url: str) -> None:
        a = parse_ads_url(url)
        self.conn = pyads.Connection(a.net_id, a.ams_port, a.route_ip)
        self.conn.open()

    def close(self) -> None:
        self.conn.close()

    def text(self) -> str:
        """``sErrorText`` (a sum read: the device gives the string's own length)."""
        return self.conn.read_list_by_name([name("sErrorText")])[name("sErrorText")]

    def read(self, short: str):
        value = self.conn.read_by_name(name(short), _type(short))
        return list(value) if isinstance(value, (list, tuple)) else value

    def write(self, short: str, value) -> None:
        self.conn.write_by_name(name(short), value, _type(short))

    def command(self, word: int, *, target=None, mask: int | None = None, timeout_s: float = 30.0,
                wait_end: bool = True) -> dict:
        """Send a command as the interface says (parameters, word, then a new id last); wait until
        the PLC took it and (``wait_end``) it ended (not busy); the PLC's state then."""
        if target is not None:
            self.write("aTargetPos", [float(x) for x in target])
        if mask is not None:
            self.write("nAxisMask", mask)
        self.write("nCmdWord", int(word))
        cmd_id = max(self.read("nCmdId"), self.read("nAckId")) + 1
        self.write("nCmdId", cmd_id)
        self.wait(lambda: self.read("nAckId") == cmd_id and (not wait_end or not self.read("bBusy")), timeout_s,
                  f"command {cmd_id} ({word}) {'ended' if wait_end else 'taken'}")
        return self.state()

    def move(self, target, **kw) -> dict:
        return self.command(Command.MOVE, target=target, **kw)

    def state(self) -> dict:
        return {short: self.read(short) for short in TRACE}

    @staticmethod
    def wait(predicate, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f"{what}: not within {timeout_s:g} s")
            time.sleep(0.003)
