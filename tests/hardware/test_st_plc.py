"""What only the ST PLC (sim.st_plc) has: its task clock, its NC's stops from outside, its failures."""

import time

import numpy as np
import pytest

pytest.importorskip("pyads")
pytest.importorskip("blark")

from hardware.raw_ads import RawAds
from trusbot.drivers.plc_interface import FAULT_WATCHDOG_BIT, Command, PlcError
from trusbot.sim.st_plc import StPlc
from trusbot.twin.robot import VirtualRobot


@pytest.fixture
def rig():
    plc = StPlc(VirtualRobot(rng=3), time_scale=2.0, watchdog_timeout_s=0.4).start()
    raw = RawAds(plc.url)
    assert raw.command(Command.HOME, mask=0xFF, timeout_s=60)["bDone"]
    yield plc, raw
    raw.close()
    plc.close()


def test_a_move_the_nc_ends_short_is_stopped_not_done(rig):
    """Before: the NC aborting a move (a stop from outside the program) left MAIN waiting for done
    for ever: the command stayed busy until trusbot's own bound ran out."""
    plc, raw = rig
    q = np.asarray(raw.read("aActualPos"))
    q[2:4] += 3.0  # 3.75 s of twin time, 1.9 s here: the halt comes long before the end
    raw.write("aTargetPos", q.tolist())
    raw.write("nCmdWord", int(Command.MOVE))
    cmd_id = raw.read("nAckId") + 1
    raw.write("nCmdId", cmd_id)
    raw.wait(lambda: raw.read("nAckId") == cmd_id and raw.read("bMoving"), 2.0, "moving")
    with plc.table.lock:
        plc.nc.halt_axis(plc.nc.axes[2])
    raw.wait(lambda: not raw.read("bBusy"), 2.0, "the command ended")
    s = raw.state()
    assert s["bError"] and s["nErrorId"] == PlcError.STOPPED and not s["bDone"] and not s["bMoving"]
    assert "axis 1 stopped before its target" in raw.text() or "stopped before its target" in raw.text()


def test_a_starved_task_does_not_count_against_trusbots_watchdog(rig):
    """The simulator's own stall (a loaded machine) is not trusbot's silence, as for the Python PLC."""
    plc, raw = rig
    raw.write("nWatchdogTrusbot", 7)
    count = raw.read("nWatchdogPlc")
    raw.wait(lambda: raw.read("nWatchdogPlc") > count + 2, 2.0, "cycles")
    with plc.table.lock:  # the task cannot cycle while this holds the lock
        time.sleep(0.6)
    raw.write("nWatchdogTrusbot", 8)
    count = raw.read("nWatchdogPlc")
    raw.wait(lambda: raw.read("nWatchdogPlc") > count + 5, 2.0, "cycles")
    assert not raw.read("nDriveFault") & FAULT_WATCHDOG_BIT
    time.sleep(0.6)  # now trusbot's counter really stands still
    raw.wait(lambda: raw.read("nDriveFault") & FAULT_WATCHDOG_BIT, 2.0, "the watchdog fault")


def test_a_failure_inside_the_program_stops_the_task(rig):
    plc, raw = rig
    main = plc.program.namespace["p_main"]
    main.v_aaxis.data.pop()  # aAxis[8] is gone: the next cycle indexes out of bounds
    raw.wait(lambda: plc.failure is not None, 2.0, "the program stopped")
    assert "MAIN.TcPOU:" in plc.failure and "array index 8 outside [1..7]" in plc.failure
    count = raw.read("nWatchdogPlc")
    time.sleep(0.05)
    assert raw.read("nWatchdogPlc") == count  # no cycle runs: trusbot sees the PLC's watchdog stand
