"""The PLC's own line of defence: a raw ADS writer that skips every check of the driver still
cannot move the positioner with the needle in, exceed a joint or Δ limit, or move after an
emergency stop before RESET and HOME — on the ST program of plc/ and on the Python PLC.

That the refusal is the PLC program's (not the twin's): the ST program with its interlock
predicate cut (F_NeedleInserted always FALSE) moves the positioner with the needle in, and with
its limit test cut (F_Within always TRUE) drives a Δ beyond its limit: the twin's drives obey.
"""

import math
import re
import shutil
import time

import numpy as np
import pytest

pytest.importorskip("pyads")

from hardware.raw_ads import RawAds
from trusbot.drivers.plc_interface import Command, PlcError, name
from trusbot.sim import make_plc
from trusbot.st.source import PLC_DIR
from trusbot.twin.robot import VirtualRobot


@pytest.fixture
def rig(plc_kind):
    plc = make_plc(plc_kind, VirtualRobot(rng=3), time_scale=20.0, watchdog_timeout_s=3.0).start()
    raw = RawAds(plc.url)
    assert raw.command(Command.HOME, mask=0xFF)["bDone"]
    yield plc, raw
    raw.close()
    plc.close()


def _refused(plc, raw, target, error):
    before = plc.robot.read_joints()
    s = raw.move(target)
    assert s["bError"] and s["nErrorId"] == error, (s, raw.text())
    np.testing.assert_array_equal(plc.robot.read_joints(), before)  # nothing moved
    return raw.text()


def test_positioner_and_probe_hold_while_the_needle_is_in(rig):
    plc, raw = rig
    q = np.asarray(raw.read("aActualPos"))
    q[7] = 5.0
    assert raw.move(q)["bDone"]
    for axis in (0, 1, 2, 5):  # probe rotation, probe translation, a top disc, a bottom disc
        bad = np.asarray(raw.read("aActualPos"))
        bad[axis] += 0.05
        assert "inserted" in _refused(plc, raw, bad, PlcError.INTERLOCK)
    bad = np.asarray(raw.read("aActualPos"))
    bad[2:4] += 0.05
    bad[7] = 0.0  # retracting and moving the positioner in one move: refused as well
    _refused(plc, raw, bad, PlcError.INTERLOCK)
    turn = np.asarray(raw.read("aActualPos"))
    turn[6] += 0.2  # the needle may turn while it is in
    assert raw.move(turn)["bDone"]


@pytest.mark.parametrize("axis, value", [(0, 2.0), (1, 150.0), (6, -4.0), (7, 101.0), (7, -0.5), (7, math.nan),
                                         (1, math.inf)])
def test_joint_limits(rig, axis, value):
    plc, raw = rig
    q = np.asarray(raw.read("aActualPos"))
    q[axis] = value
    _refused(plc, raw, q, PlcError.JOINT_LIMIT)


@pytest.mark.parametrize("stage, delta_deg", [("top", 55.0), ("top", 25.0), ("bottom", 50.5), ("bottom", 29.9)])
def test_delta_limits_of_both_stages(rig, stage, delta_deg):
    plc, raw = rig
    q = np.asarray(raw.read("aActualPos"))
    i1, i2 = (2, 3) if stage == "top" else (4, 5)
    q[i2] = q[i1] + math.radians(delta_deg)
    assert re.search(f"delta_{stage}_rad", _refused(plc, raw, q, PlcError.JOINT_LIMIT))


def test_nothing_moves_after_an_emergency_stop_until_reset_and_home(rig):
    plc, raw = rig
    q = np.asarray(raw.read("aActualPos"))
    q[2:4] += 0.3
    raw.write("bEStop", True)
    raw.wait(lambda: raw.read("bEStopLatched"), 2.0, "e-stop latched")
    _refused(plc, raw, q, PlcError.ESTOP_LATCHED)
    assert raw.command(Command.HOME, mask=0xFF)["nErrorId"] == PlcError.ESTOP_LATCHED
    assert raw.command(Command.RESET)["nErrorId"] == PlcError.RESET_REFUSED  # bEStop still TRUE
    raw.write("bEStop", False)
    raw.wait(lambda: raw.read("bEStopLatched"), 2.0, "still latched after bEStop fell")
    _refused(plc, raw, q, PlcError.ESTOP_LATCHED)  # releasing the request alone does not unlatch
    assert raw.command(Command.RESET)["bDone"]
    assert not any(raw.read("aHomed"))
    _refused(plc, raw, q, PlcError.NOT_HOMED)  # reset, not homed
    assert raw.command(Command.HOME, mask=0xFF)["bDone"]
    assert raw.move(q)["bDone"]


@pytest.fixture
def cut(tmp_path):
    """The ST PLC running a copy of plc/ with ``old`` replaced by ``new`` in ``file``, homed."""
    pytest.importorskip("blark")
    made = []

    def make(file, old, new):
        copy = tmp_path / "plc"
        shutil.copytree(PLC_DIR, copy)
        path = copy / file
        text = path.read_text()
        assert old in text
        path.write_text(text.replace(old, new))
        plc = make_plc("st", VirtualRobot(rng=3), time_scale=20.0, watchdog_timeout_s=3.0, plc_dir=copy).start()
        raw = RawAds(plc.url)
        made.append((plc, raw))
        assert raw.command(Command.HOME, mask=0xFF)["bDone"]
        return plc, raw

    yield make
    for plc, raw in made:
        raw.close()
        plc.close()


def test_the_interlock_is_the_programs_own(cut):
    plc, raw = cut("F_NeedleInserted.TcPOU", "F_NeedleInserted := NOT (", "F_NeedleInserted := FALSE AND (")
    q = np.asarray(raw.read("aActualPos"))
    q[7] = 5.0
    assert raw.move(q)["bDone"]
    q[2:4] += 0.05
    assert raw.move(q)["bDone"]  # the disc moved with the needle 5 mm in
    assert abs(plc.robot.read_joints()[2] - q[2]) < 1e-4 and plc.robot.read_joints()[7] > 4.9


def test_the_limits_are_the_programs_own(cut):
    plc, raw = cut("F_Within.TcPOU", "F_Within := fMin", "F_Within := TRUE OR fMin")
    q = np.asarray(raw.read("aActualPos"))
    q[3] = q[2] + math.radians(52.0)
    assert raw.move(q)["bDone"]  # Δ = 52° > 50°: nothing but the program refused it
    assert math.degrees(plc.robot.read_joints()[3] - plc.robot.read_joints()[2]) > 51.9


def test_homing_retracts_the_needle_first_and_alone(plc_kind):
    """Watched on the twin's axes: while the needle is out of its home, no other axis moves."""
    plc = make_plc(plc_kind, VirtualRobot(rng=3), time_scale=4.0, watchdog_timeout_s=3.0).start()
    raw = RawAds(plc.url)
    try:
        assert raw.command(Command.HOME, mask=0xFF)["bDone"]
        q = np.asarray(raw.read("aActualPos"))
        q[2:4] += 0.2
        assert raw.move(q)["bDone"]
        q = np.asarray(raw.read("aActualPos"))  # the positioner held where its encoders are
        q[7] = 8.0
        assert raw.move(q)["bDone"]
        start = plc.robot.read_joints()
        raw.write("nAxisMask", 0xFF)
        raw.write("nCmdWord", int(Command.HOME))
        cmd_id = raw.read("nAckId") + 1
        raw.write("nCmdId", cmd_id)
        samples, t = [], plc.table
        # watched in process, not over ADS: two ADS reads per sample gave too few samples of the
        # 0.4-s needle phase on a loaded machine
        while not (t.get(name("nAckId")) == cmd_id and not t.get(name("bBusy"))):
            samples.append(plc.robot.read_joints())
            time.sleep(0.001)
        samples = np.asarray(samples)
        assert raw.read("bDone")
    finally:
        raw.close()
        plc.close()
    needle_in = samples[:, 7] > 1e-6
    assert needle_in.sum() > 10 and (~needle_in).sum() > 10  # watched both phases
    np.testing.assert_array_equal(samples[needle_in][:, :7], np.broadcast_to(start[:7], (needle_in.sum(), 7)))
    assert np.abs(samples[-1, :7] - start[:7]).max() > 0.1  # then the others homed


def test_a_move_beyond_the_true_singular_delta_is_refused_and_nothing_moves(plc_kind):
    """A twin whose top d1 is 3 mm short: its singular Δ (about 47°) lies inside the 50° limit; the
    mechanism would jam there. MECHANISM (9), nothing moved, no fault latched: the next move runs."""
    import dataclasses
    from trusbot.twin.truth import twin_truth
    truth = twin_truth()
    truth = dataclasses.replace(truth, top=dataclasses.replace(truth.top, dd1=-3.0))
    plc = make_plc(plc_kind, VirtualRobot(truth=truth, rng=3), time_scale=20.0, watchdog_timeout_s=3.0).start()
    raw = RawAds(plc.url)
    try:
        assert raw.command(Command.HOME, mask=0xFF)["bDone"]
        q = np.asarray(raw.read("aActualPos"))
        q[3] = q[2] + math.radians(49.5)
        before = plc.robot.read_joints()
        s = raw.move(q)
        assert s["bError"] and s["nErrorId"] == PlcError.MECHANISM and s["nDriveFault"] == 0, (s, raw.text())
        np.testing.assert_array_equal(plc.robot.read_joints(), before)
        q = np.asarray(raw.read("aActualPos"))
        q[2:4] += 0.1
        assert raw.move(q)["bDone"]
    finally:
        raw.close()
        plc.close()
