"""The ST program of plc/ and the Python PLC answer the same ADS command scripts identically.

Two kinds of script: the ADS writes of a driver session recorded at the device
(:func:`recorded`), and scripts written for the test. Each is a sequence of ADS writes as any
client makes them (a command's parameters, its
word, a new command id last; bEStop; trusbot's watchdog counter) and of fault injections. Both
PLCs, each on a twin of the same seed, replay it; after every step the PLC's state is read once
it settled (the command taken and ended, or the e-stop latched, or the fault latched). The
traces must be identical: the ids, the flags (busy, done, error, moving, homed, e-stop), the
error ids and the drive-fault word, and the encoder positions within one count (not compared
where a stop lands mid-move: the two PLCs stop at different wall-clock instants).
"""

import math

import numpy as np
import pytest

pytest.importorskip("pyads")
pytest.importorskip("blark")

from hardware.raw_ads import TRACE, RawAds
from trusbot.drivers.plc_interface import FAULT_WATCHDOG_BIT, Command, PlcError
from trusbot.sim import make_plc
from trusbot.twin.robot import DriveConfig, VirtualRobot

HOME = DriveConfig().home_joints()
MOVE, HOME_CMD, STOP, RESET = Command.MOVE, Command.HOME, Command.STOP, Command.RESET


def _at(**offsets):
    """An absolute target: the home pose with some axes moved (axis number -> offset, rad|mm)."""
    q = HOME.copy()
    for axis, d in offsets.items():
        q[int(axis[1:]) - 1] += d
    return q.tolist()


#: Steps: ("cmd" | "start", word, target, mask) (start: until taken only) | ("write", variable, value, what
#: to wait for) |
#: ("inject", fault, axis or arg) ; a step ending with "~" does not compare positions.
#: A disc move (rad) still running when the next step comes, whatever the machine's load: 1.6 s at
#: 20x (2.5 rad took 0.16 s, and a loaded machine read a "start" step's state after its end; an
#: injected panel stop, from its own thread, came after the end)
LONG = 25.0

SCRIPTS = {
    "moves and refusals": [
        ("cmd", MOVE, _at(a3=0.3, a4=0.3), None),                   # not homed
        ("cmd", HOME_CMD, None, 0x0F),                              # a mask of fewer axes
        ("cmd", 9, None, None),                                     # not a command
        ("cmd", HOME_CMD, None, 0xFF),
        ("cmd", MOVE, _at(a3=0.3, a4=0.3), None),
        ("cmd", MOVE, _at(a3=0.3, a4=0.3, a8=5.0), None),           # the needle in
        ("cmd", MOVE, _at(a1=0.1, a3=0.3, a4=0.3, a8=5.0), None),   # probe with the needle in
        ("cmd", MOVE, _at(a3=0.3, a4=0.3, a8=150.0), None),         # beyond the insertion limit
        ("cmd", MOVE, _at(a3=0.3, a4=0.3), None),                   # needle out
        ("cmd", MOVE, _at(a3=0.3, a4=0.3 + math.radians(15)), None),  # Δ top 55°
        ("cmd", MOVE, _at(a5=-0.2, a6=-0.2 - math.radians(12)), None),  # Δ bottom 28°
        ("cmd", STOP, None, None),
        ("start", MOVE, _at(a3=LONG, a4=LONG), None, "~"),         # taken, running
        ("cmd", STOP, None, None, "~"),                             # stopped where it is
        ("cmd", MOVE, _at(a2=20.0, a7=0.5), None),
        ("start", MOVE, _at(a3=LONG, a4=LONG), None, "~"),
        ("cmd", MOVE, _at(a3=0.2, a4=0.2), None),                   # a new MOVE takes over
        ("start", MOVE, _at(a3=LONG, a4=LONG), None, "~"),
        ("cmd", HOME_CMD, None, 0xFF),                              # HOME takes over a move
        ("start", MOVE, _at(a3=LONG, a4=LONG), None, "~"),
        ("cmd", RESET, None, None, "~"),                            # RESET stops it: not homed
        ("cmd", HOME_CMD, None, 0xFF),
        ("cmd", MOVE, _at(a2=20.0, a7=math.nan), None),             # not a number
    ],
    "emergency stop and reset": [
        ("cmd", HOME_CMD, None, 0xFF),
        ("cmd", MOVE, _at(a8=8.0), None),
        ("write", "bEStop", True, "bEStopLatched"),
        ("cmd", MOVE, _at(a8=0.0), None),
        ("cmd", HOME_CMD, None, 0xFF),
        ("cmd", RESET, None, None),                                 # refused: bEStop still TRUE
        ("write", "bEStop", False, None),
        ("cmd", RESET, None, None),
        ("cmd", MOVE, _at(a8=9.0), None),                           # not homed: no advance
        ("cmd", MOVE, _at(a3=0.1, a4=0.1, a8=8.0), None),           # not homed: nothing but the needle
        ("cmd", MOVE, _at(a8=0.0), None),                           # the needle out, before homing
        ("cmd", HOME_CMD, None, 0xFF),
        ("cmd", MOVE, _at(a3=0.2, a4=0.2), None),
    ],
    "faults": [
        ("inject", "homing_switch", 5),
        ("cmd", HOME_CMD, None, 0xFF),
        ("cmd", MOVE, _at(a3=0.2, a4=0.2), None),                   # a fault is latched
        ("cmd", RESET, None, None),
        ("cmd", HOME_CMD, None, 0xFF),
        ("inject", "drive_fault", 3),
        ("cmd", MOVE, _at(a3=2.5, a4=2.5), None, "~"),             # the drive faults half-way (0.16 s)
        ("cmd", MOVE, _at(), None, "~"),
        ("cmd", RESET, None, None, "~"),
        ("cmd", HOME_CMD, None, 0xFF),
        ("inject", "panel_stop", "1"),
        ("cmd", MOVE, _at(a3=LONG, a4=LONG), None, "~"),           # the panel's stop half-way (0.8 s)
        ("cmd", MOVE, _at(a3=0.5, a4=0.5), None),                   # not a fault: moves go on
    ],
    "trusbot's watchdog": [
        ("cmd", HOME_CMD, None, 0xFF),
        ("write", "nWatchdogTrusbot", 5, "watchdog"),               # then it stands still
        ("cmd", MOVE, _at(a3=0.2, a4=0.2), None),
        ("cmd", RESET, None, None),
        ("write", "nWatchdogTrusbot", 0, None),                     # left cleanly: disarmed
        ("cmd", HOME_CMD, None, 0xFF),
        ("cmd", MOVE, _at(a3=0.2, a4=0.2), None),
    ],
}


def _replay(kind, script):
    plc = make_plc(kind, VirtualRobot(rng=3, scenario="ideal"), time_scale=20.0, watchdog_timeout_s=0.3).start()
    raw = RawAds(plc.url)
    trace = []
    try:
        for step in script:
            if step[0] == "inject":
                plc.inject(step[1], **({"axis": step[2]} if isinstance(step[2], int) else {"arg": step[2]}))
                continue
            if step[0] in ("cmd", "start"):
                _, word, target, mask = step[:4]
                state = raw.command(word, target=target, mask=mask, wait_end=step[0] == "cmd")
            else:
                _, variable, value, until = step
                raw.write(variable, value)
                if until == "watchdog":
                    raw.wait(lambda: raw.read("nDriveFault") & FAULT_WATCHDOG_BIT, 5.0, "the watchdog fault")
                elif until is not None:
                    raw.wait(lambda u=until: raw.read(u), 5.0, until)
                count = raw.read("nWatchdogPlc")
                raw.wait(lambda c=count: raw.read("nWatchdogPlc") >= c + 4, 5.0, "four PLC cycles")
                state = raw.state()
            trace.append((step, state, step[-1] != "~"))
        resolution = np.asarray(raw.read("aResolution"))
    finally:
        raw.close()
        plc.close()
    return trace, resolution


@pytest.mark.parametrize("name", SCRIPTS)
def test_both_plcs_answer_a_script_identically(name):
    python, resolution = _replay("python", SCRIPTS[name])
    st, st_resolution = _replay("st", SCRIPTS[name])
    np.testing.assert_array_equal(st_resolution, resolution)
    for (step, a, positions), (_, b, _) in zip(python, st):
        flags = {k: a[k] for k in TRACE if k != "aActualPos"}
        assert {k: b[k] for k in flags} == flags, (name, step)
        if positions:
            off = np.abs(np.asarray(a["aActualPos"]) - np.asarray(b["aActualPos"]))
            assert np.all(off <= resolution * (1 + 1e-9)), (name, step, off / resolution)


def test_the_scripts_cover_every_refusal_and_fault():
    """The scripts reach every error id a PLC program can answer here but MECHANISM (this twin's
    true singular Δ lies beyond the Δ limits the PLC checks first; test_plc_defence makes a twin
    whose does not, for both PLCs)."""
    trace = [s for name in SCRIPTS for s in _replay("st", SCRIPTS[name])[0]]
    seen = {state["nErrorId"] for _, state, _ in trace}
    assert seen >= set(PlcError) - {PlcError.MECHANISM}, set(PlcError) - seen


@pytest.fixture(scope="module")
def recorded():
    """The ADS writes of a real driver session (AdsRobot against the Python PLC), recorded at the
    device: homing, moves, the needle in and out, a stop, an emergency stop, reset and homing
    again. trusbot's watchdog counter is left out (the replay's PLCs have it disarmed)."""
    from trusbot.drivers.ads import AdsRobot
    from trusbot.sim import ads_server

    writes = []
    inner = ads_server._Handler._write

    def recording(self, group, offset, value):
        err = inner(self, group, offset, value)
        sym = self.table.resolve(group, offset)
        if not err and sym is not None and sym.writable and not sym.name.endswith("nWatchdogTrusbot"):
            writes.append((sym.name, self.table.get(sym.name)))
        return err

    ads_server._Handler._write = recording
    try:
        plc = make_plc("python", VirtualRobot(rng=3, scenario="ideal"), time_scale=20.0, watchdog_timeout_s=3.0)
        with plc, AdsRobot(plc.url, watchdog_timeout_s=3.0) as robot:
            robot.home()
            q = robot.read_joints()
            q[2:4] += 0.3
            robot.move_joints(q)
            q = robot.read_joints()
            q[7] = 6.0
            robot.move_joints(q)
            q = robot.read_joints()
            q[6] += 0.4
            robot.move_joints(q)
            q[7] = 0.0
            robot.move_joints(q)  # the needle out, the rest held
            robot.stop()
            q = robot.read_joints()
            q[1] += 15.0
            robot.move_joints(q)
            robot.emergency_stop()
            robot.reset()
            robot.home()
            q = robot.read_joints()
            q[4:6] -= 0.2
            robot.move_joints(q)
    finally:
        ads_server._Handler._write = inner
    return writes


def _replay_writes(kind, writes):
    plc = make_plc(kind, VirtualRobot(rng=3, scenario="ideal"), time_scale=20.0, watchdog_timeout_s=3.0).start()
    raw = RawAds(plc.url)
    trace = []
    try:
        for symbol, value in writes:
            short = symbol.split(".", 1)[1]
            raw.write(short, value)
            if short == "nCmdId":
                raw.wait(lambda v=value: raw.read("nAckId") == v and not raw.read("bBusy"), 30.0, f"command {value}")
            elif short == "bEStop" and value:
                raw.wait(lambda: raw.read("bEStopLatched"), 5.0, "e-stop latched")
            else:
                continue
            trace.append((short, value, raw.state()))
        resolution = np.asarray(raw.read("aResolution"))
    finally:
        raw.close()
        plc.close()
    return trace, resolution


def test_a_recorded_driver_session_replays_identically_on_both(recorded):
    assert sum(1 for s, _ in recorded if s.endswith("nCmdId")) >= 10
    python, resolution = _replay_writes("python", recorded)
    st, _ = _replay_writes("st", recorded)
    assert len(python) == len(st) >= 11
    for (short, value, a), (_, _, b) in zip(python, st):
        assert {k: b[k] for k in TRACE if k != "aActualPos"} == {k: a[k] for k in TRACE if k != "aActualPos"}, \
            (short, value)
        off = np.abs(np.asarray(a["aActualPos"]) - np.asarray(b["aActualPos"]))
        assert np.all(off <= resolution * (1 + 1e-9)), (short, value, off / resolution)
    assert all(s["bDone"] for _, _, s in python if not s["bError"])  # the session's commands all ran
