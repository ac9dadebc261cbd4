"""The ADS driver against the PLC simulator, through pyads on loopback.

Each test waits on conditions with a bound; the simulator runs 20× faster than
real time so that moves and homing take tens of milliseconds.
"""

import time

import numpy as np
import pytest

pyads = pytest.importorskip("pyads")

from trusbot.drivers.ads import AdsRobot, parse_ads_url  # noqa: E402
from trusbot.drivers.plc_interface import FAULT_WATCHDOG_BIT, Command, name  # noqa: E402
from trusbot.errors import (ConfigError, DriverConnectionError, DriverError, DriverLinkError,  # noqa: E402
                            DriverTimeoutError, EmergencyStopError, HardwareFault, InterlockError,
                            JointLimitError, MoveNotArrivedError, PlcUnreachableError, ReadingFault)
from trusbot.sim.ads_server import AdsDevice, SymbolTable  # noqa: E402
from trusbot.sim import make_plc  # noqa: E402
from trusbot.twin.robot import VirtualRobot  # noqa: E402
from waiting import wait_until  # noqa: E402


# Watchdogs of 3 s where they are not under test: a busy machine may delay a thread by a second.
@pytest.fixture
def plc(plc_kind):
    with make_plc(plc_kind, VirtualRobot(rng=3), time_scale=20.0, watchdog_timeout_s=3.0) as p:
        yield p


@pytest.fixture
def robot(plc):
    r = AdsRobot(plc.url, watchdog_timeout_s=3.0)
    yield r
    r.close()


@pytest.fixture
def homed(robot):
    robot.home()
    return robot


@pytest.fixture
def slow(plc_kind):
    """A PLC at twice real time: a 1-rad disc move takes 0.6 s of wall time."""
    with make_plc(plc_kind, VirtualRobot(rng=3), time_scale=2.0, watchdog_timeout_s=3.0) as p:
        p.home_at_once()
        # the driver's own frozen-encoder bound (1 s): a shorter one took a stopped axis whose PLC
        # had not yet said so (a loaded machine delays the simulated PLC's cycle) for a frozen one
        r = AdsRobot(p.url, watchdog_timeout_s=3.0)
        yield p, r
        r.close()


def _disc_move(q, d=0.3):
    q = q.copy()
    q[2:4] += d
    return q


# ---------------------------------------------------------------- addresses
@pytest.mark.parametrize("url, match", [
    ("twin", "not an ADS URL"),
    ("ads://1.2.3.4.1:851@host", "six numbers"),
    ("ads://1.2.3.4.1.300:851@host", "six numbers"),
    ("ads://1.2.3.4.1.1:x@host", "AMS port 'x'"),
    ("ads://1.2.3.4.1.1:851@", "host missing"),
    ("ads://1.2.3.4.1.1:851@host:99999", "TCP port '99999'"),
    ("ads://1.2.3.4.1.1@host", "malformed"),
])
def test_bad_urls_are_refused_naming_the_part(url, match):
    with pytest.raises(ConfigError, match=match):
        parse_ads_url(url)


def test_url_round_trip():
    a = parse_ads_url("ads://5.80.201.232.1.1:851@192.168.1.10")
    assert (a.tcp_port, a.route_ip, a.url) == (48898, "192.168.1.10", "ads://5.80.201.232.1.1:851@192.168.1.10")


# ---------------------------------------------------------------- normal operation
def test_home_then_move_is_confirmed_by_the_encoders(plc, robot):
    assert not robot.homed
    robot.home()
    assert robot.homed and robot.fault is None
    np.testing.assert_allclose(robot.read_joints(), plc.robot.read_joints())
    target = _disc_move(robot.read_joints())
    duration = robot.move_joints(target)
    assert duration > 0 and not robot.is_moving()
    resolution = plc.robot.drive.resolution()
    assert np.all(np.abs(robot.read_joints() - target) <= resolution)


def test_move_without_wait_reports_motion_until_done(slow):
    plc, r = slow
    target = _disc_move(r.read_joints(), 3.0)  # 1.8 s here: a loaded machine's delay is far less
    r.move_joints(target, wait=False)
    assert r.is_moving()
    r.wait()
    assert not r.is_moving()


def test_stop_leaves_the_robot_between_start_and_target(plc_kind):
    slow = make_plc(plc_kind, VirtualRobot(rng=4), time_scale=1.0).start()
    slow.home_at_once()  # saves the real-time homing (the ST PLC's is a HOME command: before the driver)
    with AdsRobot(slow.url) as r:
        start = r.read_joints()
        target = _disc_move(start, 2.0)  # 2.5 s: a loaded machine's delay before the stop is far less
        r.move_joints(target, wait=False)
        wait_until(lambda: r.read_joints()[2] > start[2] + 0.05, what="motion started")
        r.stop()
        q = r.read_joints()
        assert not r.is_moving()
        assert start[2] < q[2] < target[2]
        c0 = slow.cycles
        wait_until(lambda: slow.cycles >= c0 + 10, what="ten PLC cycles")  # a stopped robot stays put
        np.testing.assert_array_equal(r.read_joints(), q)
    slow.close()


# ---------------------------------------------------------------- refusals
def test_limit_refused_locally_and_nothing_sent(plc, homed):
    before = plc.table.get(name("nCmdId"))
    q = homed.read_joints()
    q[7] = 1e4
    with pytest.raises(JointLimitError, match="needle_insertion_mm"):
        homed.move_joints(q)
    assert plc.table.get(name("nCmdId")) == before


def test_not_homed_refused(robot):
    with pytest.raises(InterlockError, match="not homed"):
        robot.move_joints(_disc_move(robot.read_joints()))


def test_an_unhomed_refusal_names_what_would_move_as_the_twins_does(robot):
    """One rule (safety.check_unhomed_move) for every driver. Before: the ADS driver's own copy
    said only 'only a needle retraction may move before', not which joints would move."""
    with pytest.raises(InterlockError, match=r"not homed.*theta_t1_rad, theta_t2_rad would move"):
        robot.move_joints(_disc_move(robot.read_joints()))
    with pytest.raises(InterlockError, match=r"not homed.*theta_t1_rad, theta_t2_rad would move"):
        VirtualRobot(rng=3).move_joints(_disc_move(VirtualRobot(rng=3).read_joints()))


def test_positioner_refused_while_the_needle_is_inserted(homed):
    q = homed.read_joints()
    q[7] = 5.0
    homed.move_joints(q)
    with pytest.raises(InterlockError, match="needle is inserted"):
        homed.move_joints(_disc_move(q))


def test_plc_refusal_carries_its_error_id(robot):
    """The PLC refuses on its own too (here: a move sent past the driver's checks, unhomed)."""
    with pytest.raises(InterlockError, match=r"error 1 NOT_HOMED\): the robot is not homed"):
        robot._command(Command.MOVE, target=_disc_move(robot.read_joints()))


# ---------------------------------------------------------------- stops
def test_emergency_stop_latches_until_reset_and_homing(plc, homed):
    target = _disc_move(homed.read_joints(), 1.0)
    homed.move_joints(target, wait=False)
    homed.emergency_stop()
    assert homed.estop_latched and not homed.is_moving()
    with pytest.raises(EmergencyStopError, match="latched"):
        homed.move_joints(target)
    with pytest.raises(EmergencyStopError):
        homed.home()
    homed.reset()
    assert not homed.estop_latched and not homed.homed
    homed.home()
    homed.move_joints(target)


# ---------------------------------------------------------------- injected faults
def test_drive_fault_during_a_move(plc, homed):
    plc.inject("drive_fault", axis=3)
    target = _disc_move(homed.read_joints(), 1.0)
    with pytest.raises(HardwareFault, match=r"error 3 DRIVE_FAULT.*axis 3 \(theta_t1_rad\)"):
        homed.move_joints(target)
    assert "16#4" in homed.fault and not homed.is_moving()
    assert np.abs(homed.read_joints()[2] - target[2]) > 0.1  # it did not get there
    with pytest.raises(HardwareFault, match="reset"):
        homed.move_joints(target)
    homed.reset()
    homed.home()
    homed.move_joints(target)
    assert homed.fault is None


def test_homing_switch_that_never_trips(plc, robot):
    plc.inject("homing_switch", axis=5)
    with pytest.raises(HardwareFault, match=r"error 6 HOMING_SWITCH.*theta_b1_rad switch never tripped"):
        robot.home()
    assert not robot.homed and "switch never tripped" in robot.fault
    with pytest.raises(HardwareFault, match="reset"):
        robot.home()
    robot.reset()
    robot.home()  # the switch works again
    assert robot.homed


def test_stale_plc_watchdog_is_a_fault(plc, homed):
    homed.watchdog_timeout_s = 0.5
    plc.inject("plc_watchdog_stale")
    wait_until(lambda: homed.fault is not None, what="driver reports the stale PLC watchdog")
    assert "watchdog" in homed.fault
    with pytest.raises(HardwareFault, match="watchdog"):
        homed.move_joints(homed.read_joints())
    plc.clear_faults()
    homed.reset()
    homed.home()
    homed.move_joints(_disc_move(homed.read_joints()))


def test_plc_stops_the_axes_when_trusbots_watchdog_goes_stale(plc_kind):
    """A client that stops counting: the PLC halts a move and latches the watchdog bit."""
    plc = make_plc(plc_kind, VirtualRobot(rng=6), watchdog_timeout_s=0.3).start()
    a = parse_ads_url(plc.url)
    conn = pyads.Connection(a.net_id, a.ams_port, a.route_ip)
    conn.open()
    try:
        plc.home_at_once()
        conn.write_by_name(name("nWatchdogTrusbot"), 7, pyads.PLCTYPE_UDINT)
        q = plc.robot.read_joints()
        # 7.5 s of motion: the PLC's watchdog (0.3 s) must end it, even on a machine that starves the PLC
        conn.write_by_name(name("aTargetPos"), list(_disc_move(q, 6.0)), pyads.PLCTYPE_LREAL * 8)
        conn.write_by_name(name("nCmdWord"), 1, pyads.PLCTYPE_UDINT)
        taken = conn.read_by_name(name("nAckId"), pyads.PLCTYPE_UDINT)  # the ST PLC homed by a command
        conn.write_by_name(name("nCmdId"), taken + 1, pyads.PLCTYPE_UDINT)
        wait_until(lambda: conn.read_by_name(name("nDriveFault"), pyads.PLCTYPE_UDINT) & FAULT_WATCHDOG_BIT,
                   what="watchdog fault latched")
        assert not conn.read_by_name(name("bMoving"), pyads.PLCTYPE_BOOL)
        assert conn.read_by_name(name("nErrorId"), pyads.PLCTYPE_UDINT) == 7
        assert plc.robot.read_joints()[2] < q[2] + 6.0 - 0.1
    finally:
        conn.close()
        plc.close()


def test_link_drop_is_a_fault_until_the_driver_reconnects_by_itself_and_reset(plc, homed):
    """ADS error -1 of a dropped link is a DriverLinkError (was a plain DriverError under load);
    the driver reconnects by itself (before: reconnect() by hand), the fault stays until reset."""
    plc.inject("link_drop", refuse_s=0.3)
    with pytest.raises(DriverLinkError, match=r"link to the PLC at ads://[\d.]+:851@127.0.0.1:\d+ lost"):
        wait_until(lambda: homed.read_joints() is None, 10.0, "the read that meets the dropped link")
    assert "link to the PLC at" in homed.fault
    wait_until(lambda: homed.connected, timeout_s=10.0, what="the driver reconnected by itself")
    with pytest.raises(HardwareFault, match="link to the PLC at .* lost"):
        homed.move_joints(homed.read_joints())  # nothing moves by itself after a fault
    homed.reset()
    homed.home()
    homed.move_joints(_disc_move(homed.read_joints()))
    assert homed.fault is None


def _try(fn):
    try:
        fn()
        return True
    except DriverError:
        return False


# ---------------------------------------------------------------- errors of the link
def test_unknown_symbol_maps_to_a_driver_error_with_the_ads_code(robot):
    with pytest.raises(DriverError, match="ADS error 1808"):
        robot._io("reading a missing variable", robot._conn.read_by_name, "GVL_Trusbot.nMissing",
                  pyads.PLCTYPE_UDINT)


def test_writing_a_plc_owned_variable_is_refused_by_the_device(robot):
    with pytest.raises(DriverError, match="ADS error 1796"):
        robot._io("writing aActualPos", robot._conn.write_by_name, name("aActualPos"),
                  [0.0] * 8, pyads.PLCTYPE_LREAL * 8)


def test_a_plc_without_the_interface_is_refused_on_connect():
    with AdsDevice(SymbolTable()) as device, pytest.raises(DriverError, match="ADS error 1808"):
        AdsRobot(f"ads://127.0.0.1.1.1:851@127.0.0.1:{device.tcp_port}")


def test_no_plc_at_the_address():
    with AdsDevice(SymbolTable()) as device:
        port = device.tcp_port
    with pytest.raises(PlcUnreachableError, match=rf"cannot reach the PLC at ads://127.0.0.1.1.2:851@127.0.0.1:{port}"
                       r": ADS error \d+"):  # the URL keeps its port; not "link lost": never reached
        AdsRobot(f"ads://127.0.0.1.1.2:851@127.0.0.1:{port}", request_timeout_s=0.3)
    assert issubclass(PlcUnreachableError, DriverConnectionError)


@pytest.mark.parametrize("plc_kind", ["python"])  # no PLC cycle runs here: nothing of the program to test
def test_a_plc_task_that_does_not_acknowledge_times_out(plc_kind):
    plc = make_plc(plc_kind, VirtualRobot(rng=5))
    plc.device.start()  # the ADS device answers, the PLC task never runs
    try:
        with AdsRobot(plc.url, ack_timeout_s=0.2) as r, \
                pytest.raises(DriverTimeoutError, match=r"did not acknowledge command \d+ \(STOP\)"):
            r.stop()
    finally:
        plc.device.close()


def test_a_move_not_reported_done_in_time_is_a_timeout_and_is_stopped(slow):
    plc, homed = slow
    target = _disc_move(homed.read_joints(), 2.0)  # 1.25 s here (at 20x: 125 ms, which a loaded machine let end)
    homed.move_joints(target, wait=False)
    with pytest.raises(DriverTimeoutError, match=r"did not report command \d+ done within 0.01 s; a stop was sent"):
        homed.wait(timeout_s=0.01)
    assert not homed.is_moving()
    assert np.abs(homed.read_joints()[2] - target[2]) > 0.1  # not assumed reached: it is not there


def test_a_clean_close_leaves_no_watchdog_fault_a_dead_client_does(plc):
    """The PLC's watchdog is 0.3 s only while no session should be counting: during a session a
    loaded machine delayed the driver's 0.1-s counting past 0.3 s (failed so on the ST PLC)."""
    first = AdsRobot(plc.url)
    first.home()
    first.close()  # writes 0: left cleanly
    plc.watchdog_timeout_s = 0.3  # a PLC still armed would fault within the 0.5 s below
    c0 = plc.cycles  # the PLC task runs longer than its watchdog timeout (cycles, not a guessed sleep)
    wait_until(lambda: plc.cycles >= c0 + int(0.5 / plc.cycle_s), what="0.5 s of PLC cycles")
    plc.watchdog_timeout_s = 3.0
    with AdsRobot(plc.url) as second:
        assert second.fault is None and second.homed  # the next session goes on
        second.move_joints(_disc_move(second.read_joints()))
        wait_until(lambda: plc.table.get(name("nWatchdogTrusbot")) > 1, what="the second session counting")
        plc.watchdog_timeout_s = 0.3
        second._closing.set()  # the watchdog thread ends: as if the process died
        wait_until(lambda: second.fault is not None, what="the PLC's watchdog fault")
        assert "watchdog" in second.fault


@pytest.mark.parametrize("kw, match", [({"host": "0.0.0.0"}, "loopback only"), ({"time_scale": 0}, "time_scale")])
def test_simulator_options_are_checked(plc_kind, kw, match):
    with pytest.raises(ConfigError, match=match):
        make_plc(plc_kind, VirtualRobot(rng=1), **kw)


def test_unknown_injected_fault(plc):
    with pytest.raises(ConfigError, match="unknown fault 'melt'"):
        plc.inject("melt")
    with pytest.raises(ConfigError, match="axis 9 is not in 1..8"):
        plc.inject("drive_fault", axis=9)


def test_after_an_emergency_stop_only_a_needle_retraction_moves_before_homing(homed):
    q = homed.read_joints()
    q[7] = 8.0
    homed.move_joints(q)
    homed.emergency_stop()
    homed.reset()
    assert not homed.homed
    advance = q.copy()
    advance[7] = 9.0
    with pytest.raises(InterlockError, match="not homed"):
        homed.move_joints(advance)
    retract = homed.read_joints()
    retract[7] = 0.0
    homed.move_joints(retract)  # the needle comes out before homing, alone
    assert homed.read_joints()[7] == 0.0


# ---------------------------------------------------------------- encoder resolution
def test_driver_takes_the_encoder_resolution_from_the_plc(plc, robot):
    np.testing.assert_array_equal(robot.resolution, plc.robot.drive.resolution())


def test_moves_are_checked_with_one_count_of_tolerance_for_held_axes(plc, homed, monkeypatch):
    """A drive stops at the nearest count, possibly a fraction beyond a limit: a held axis may
    read one count beyond it, so the insert step after an alignment at Δ = 50° is not refused."""
    import trusbot.drivers.ads as ads
    seen = []
    real = ads.check_move
    monkeypatch.setattr(ads, "check_move", lambda *a: (seen.append(a), real(*a))[1])
    q = homed.read_joints()
    q[7] = 1.0
    homed.move_joints(q)
    assert len(seen) == 1 and len(seen[0]) == 4
    np.testing.assert_array_equal(seen[0][3], plc.robot.drive.resolution())


@pytest.mark.parametrize("plc_kind", ["python"])  # the ST PLC publishes aResolution every cycle over the poke
def test_a_plc_reporting_an_impossible_resolution_is_refused_on_connect(plc):
    plc.table.set(name("aResolution"), [-1.0] * 8)
    with pytest.raises(DriverError, match="aResolution"):
        AdsRobot(plc.url, watchdog_timeout_s=3.0)


# ---------------------------------------------------------------- issue 19: arrival measured, never assumed
def _stopped_short(plc, target, axis=2):
    """The twin's true axes stand still, short of the target."""
    q = plc.robot.read_joints()
    wait_until(lambda: not plc.robot.is_moving(), 3.0, "the axes stopped")
    return abs(plc.robot.read_joints()[axis] - target[axis]) > 0.05 and np.allclose(q[:2], target[:2])


def _move_under(slow, fault, exc, match, arg=None):
    """Inject ``fault``, move a disc pair by 2 rad (1.25 s here, half-way at 0.6 s: a loaded machine's
    delay in the injection or the driver's stop is far less): the move raises ``exc`` and the axes stop short."""
    plc, r = slow
    plc.inject(fault, arg=arg)
    target = _disc_move(r.read_joints(), 2.0)
    with pytest.raises(exc, match=match):
        r.move_joints(target)
    assert _stopped_short(plc, target)
    return r, target


def test_a_stop_from_the_machine_panel_is_not_an_arrival(slow):
    r, target = _move_under(slow, "panel_stop", MoveNotArrivedError, r"error 11 STOPPED.*panel")
    assert r.fault is None  # a stop, not a fault: new moves allowed
    r.move_joints(target)
    assert np.all(np.abs(r.read_joints() - target) <= r.resolution)


def test_a_stop_from_a_second_ads_client_is_not_an_arrival(slow):
    """Before: nAckId changed to the HMI's STOP and wait() returned as if arrived."""
    r, target = _move_under(slow, "hmi_stop", MoveNotArrivedError,
                            r"stopped by command \d+ \(STOP\) that trusbot did not send")
    r.move_joints(target)  # the HMI's id does not collide with the driver's next one


def test_done_without_arrival_is_a_fault_and_stops_the_axes(slow):
    """Before: bDone was taken as arrival while the axes still moved (the STOP reached them)."""
    r, target = _move_under(slow, "done_early", ReadingFault,
                            r"reports command \d+ \(MOVE\) done, but the encoders read theta_t")
    assert "bDone contradicts the encoders" in r.fault
    with pytest.raises(HardwareFault, match="reset"):
        r.move_joints(target)


def test_a_late_moving_flag_does_not_end_the_move(slow):
    # At twice real time a 3-rad move takes 1.8 s and the flag is 1 s late: a machine that delays
    # this thread by tens of milliseconds (CI's, at 20x the move took 60 ms) still sees both.
    plc, r = slow
    plc.inject("moving_flag_late", arg="1000")
    target = _disc_move(r.read_joints(), 3.0)
    r.move_joints(target, wait=False)
    assert not r.status().moving  # the PLC's flag says still
    assert r.is_moving()          # the command has not ended
    r.wait()
    assert np.all(np.abs(r.read_joints() - target) <= r.resolution)


@pytest.mark.parametrize("fault", ["encoder_nan", "encoder_inf", "encoder_negative"])
def test_an_impossible_needle_reading_is_a_fault_and_holds_the_positioner(plc_kind, plc, homed, fault):
    if plc_kind == "st" and fault != "encoder_nan":
        pytest.skip("the ST PLC: encoder_nan stands for the lies the device serves to either PLC")
    """Before: a NaN or negative needle passed check_move and positioner MOVEs were sent."""
    q = homed.read_joints()
    q[7] = 30.0
    homed.move_joints(q)
    sent = plc.table.get(name("nCmdId"))
    plc.inject(fault)
    wait_until(lambda: homed.fault is not None, 3.0, "the driver saw the reading")
    assert "needle_insertion_mm" in homed.fault
    with pytest.raises((ReadingFault, HardwareFault)):
        homed.move_joints(_disc_move(q))
    with pytest.raises(ReadingFault, match="needle_insertion_mm"):
        homed.read_joints()
    assert plc.table.get(name("nCmdWord")) != Command.MOVE or plc.table.get(name("nCmdId")) == sent
    np.testing.assert_allclose(plc.robot.read_joints()[2:6], q[2:6])  # the positioner never moved
    homed.reset()  # the injected glitch ends at RESET: the robot recovers by reset and homing
    homed.home()
    homed.move_joints(_disc_move(homed.read_joints()))
    assert homed.fault is None


def test_a_frozen_encoder_is_a_fault_and_stops_the_move(slow):
    plc, r = slow
    r.frozen_s = 0.15  # found at once (the move takes 2 s)
    plc.inject("encoder_frozen")  # the needle's
    target = r.read_joints()
    target[7] = 20.0  # 4 s at 5 mm/s: 2 s here
    with pytest.raises(ReadingFault, match=r"axis 8 \(needle_insertion_mm\) reads 0 unchanged .* frozen"):
        r.move_joints(target)
    assert _stopped_short(plc, target, axis=7)


@pytest.mark.parametrize("plc_kind", ["python"])  # a lie served by the device, below either PLC program
def test_a_command_never_acknowledged_is_stopped(slow):
    """Before: 'nothing assumed done' while the move ran on; now a STOP goes out first."""
    slow[1].ack_timeout_s = 0.1
    r, _ = _move_under(slow, "ack_never", DriverTimeoutError,
                       r"did not acknowledge command \d+ \(MOVE\).*a stop was sent")
    assert r.stops[-1].stop_acked is not None and "acknowledge" in r.fault


def test_motion_without_an_acknowledgement_is_stopped_at_once(slow):
    """The axes move under a command the PLC has not acknowledged: no need to wait for the ack timeout."""
    slow[1].ack_timeout_s = 10.0
    t0 = time.monotonic()
    _move_under(slow, "ack_never", DriverTimeoutError, r"did not acknowledge command \d+ \(MOVE\).*but the axes move")
    assert time.monotonic() - t0 < 5.0


@pytest.mark.parametrize("plc_kind", ["python"])  # a lie served by the device, below either PLC program
@pytest.mark.parametrize("duration", ["nan", "huge", "negative"])
def test_an_absurd_expected_duration_is_not_believed(slow, duration):
    """Before: a NaN or 1e12-s duration made wait() wait forever."""
    _move_under(slow, "done_never", ReadingFault, r"expects command \d+ \(MOVE\) to take .* s, not a duration",
                arg=duration)


@pytest.mark.parametrize("plc_kind", ["python"])  # a lie served by the device, below either PLC program
def test_done_never_times_out_on_trusbots_own_bound(plc):
    r = AdsRobot(plc.url, watchdog_timeout_s=3.0, move_margin_s=0.2)
    try:
        r.home()
        plc.inject("done_never")
        target = _disc_move(r.read_joints(), 0.2)  # 0.25 s at 0.8 rad/s: bound 0.575 s
        t0 = time.monotonic()
        with pytest.raises(DriverTimeoutError, match=r"within 0.57 s, trusbot's bound"):
            r.move_joints(target)
        assert time.monotonic() - t0 < 5.0
        assert "trusbot's bound" in r.fault and not plc.robot.is_moving()
    finally:
        r.close()


def test_a_drive_fault_during_homing(plc, robot):
    plc.inject("drive_fault", axis=3)
    with pytest.raises(HardwareFault, match=r"axis 3 \(theta_t1_rad\) faulted during homing"):
        robot.home()
    assert not robot.homed


def test_a_stale_plc_watchdog_stops_the_move(slow):
    """Before: the driver raised but sent no STOP; the move ran on."""
    plc, r = slow
    r.watchdog_timeout_s = 0.2
    target = _disc_move(r.read_joints(), 3.0)  # 1.9 s here: the stale watchdog is seen after 0.2 s
    r.move_joints(target, wait=False)
    plc.inject("plc_watchdog_stale")
    with pytest.raises(HardwareFault, match="watchdog counter has not changed"):
        r.wait()
    assert _stopped_short(plc, target)


def test_a_command_that_ends_not_done_while_the_axes_move_is_stopped(slow):
    """bBusy FALSE, neither done nor in error, while bMoving says the axes go on: the command's end
    is no stop of the axes. Before: the driver raised MoveNotArrivedError and sent no STOP; the
    move ran on to its target."""
    plc, r = slow
    target = _disc_move(r.read_joints(), 3.0)  # 1.9 s here
    r.move_joints(target, wait=False)
    wait_until(lambda: plc.robot.is_moving(), 3.0, "the axes move")
    plc.table.serve_as(name("bBusy"), lambda true: False)  # the command ends, not done, no error
    with pytest.raises(MoveNotArrivedError, match="ended neither done nor in error.*still moved.*stop was sent"):
        r.wait()
    assert _stopped_short(plc, target)
    assert r.stops and "neither done nor in error" in r.stops[-1].reason


def test_a_command_that_ends_in_a_fault_while_the_axes_move_is_stopped(slow):
    """bError with a drive fault while bMoving says the axes go on: the error ends no motion.
    Before: the driver raised the HardwareFault and sent no STOP; the move ran on to its target."""
    plc, r = slow
    target = _disc_move(r.read_joints(), 3.0)  # 1.9 s here
    r.move_joints(target, wait=False)
    wait_until(lambda: plc.robot.is_moving(), 3.0, "the axes move")
    plc.table.serve_as(name("nErrorId"), lambda true: 3)  # DRIVE_FAULT
    plc.table.serve_as(name("bError"), lambda true: True)
    with pytest.raises(HardwareFault, match="error 3 DRIVE_FAULT"):
        r.wait()
    assert _stopped_short(plc, target)
    assert r.stops and "DRIVE_FAULT" in r.stops[-1].reason


def test_a_fresh_driver_sees_a_stale_plc_watchdog_before_any_move(plc):
    """Before: a new process saw no fault for a second and moved (collect --resume took 9-10 poses)."""
    plc.home_at_once()
    plc.inject("plc_watchdog_stale")
    with AdsRobot(plc.url, watchdog_timeout_s=0.3) as r:
        assert "watchdog counter stood still" in r.fault
        with pytest.raises(HardwareFault, match="watchdog"):
            r.move_joints(_disc_move(r.read_joints()))


@pytest.mark.parametrize("plc_kind", ["python"])  # homes at once mid-session (the ST PLC's is a HOME command)
def test_a_link_lost_during_a_move_is_stopped_when_it_is_back(plc_kind):
    """Before: the driver never reconnected and the move ran on to its end unwatched."""
    with make_plc(plc_kind, VirtualRobot(rng=3), time_scale=1.0, watchdog_timeout_s=10.0) as plc, \
            AdsRobot(plc.url, watchdog_timeout_s=3.0) as r:
        plc.home_at_once()
        _link_lost_during_a_move(plc, r)


def _link_lost_during_a_move(plc, r):
    start = r.read_joints()
    target = _disc_move(start, 5.0)  # 6.25 s: the link's loss, its return and the stop take far less
    r.move_joints(target, wait=False)
    wait_until(lambda: plc.robot.read_joints()[2] > start[2] + 0.1, 3.0, "moving")
    plc.inject("link_drop", refuse_s=0.2)
    with pytest.raises(DriverLinkError, match=r"during command \d+ \(MOVE\)"):
        r.wait()
    wait_until(lambda: r.connected and r.stops[-1].stop_acked is not None, 10.0, "reconnected and stopped")
    assert _stopped_short(plc, target) and "during command" in r.fault
    r.reset()
    assert not r.homed  # re-home required
    plc.home_at_once()  # (the real-time homing is another test's)
    r.move_joints(_disc_move(r.read_joints(), 0.05))


@pytest.mark.parametrize("plc_kind", ["python"])  # the device's reply delay, below either PLC program
def test_a_reply_slower_than_the_reply_timeout_is_retried_not_a_lost_link(plc):
    """Before: one reply later than the 1-s ADS timeout (a loaded machine) was a lost link and
    aborted clean collections. The stall is the server's (one reply held 1.2 s)."""
    with AdsRobot(plc.url, watchdog_timeout_s=5.0, request_timeout_s=1.0) as r:
        held = []

        def slow_once(value):
            if not held:
                held.append(time.monotonic())
                time.sleep(1.2)  # the PLC's reply is late: that is what the test is about
            return value
        plc.table.serve_as(name("aActualPos"), slow_once)
        r.read_joints()
        assert held and r.fault is None and r.connected


def test_a_move_commanded_by_another_ads_client_is_a_fault_and_is_stopped(slow):
    """Another client (an HMI) sending a MOVE of its own: the robot is stopped and the fault latched.
    On the twice-real-time PLC: at 20x the move took 190 ms, and a loaded machine let it end before
    the driver's monitor saw the foreign command (failed under load, -n 2 beside CPU hogs)."""
    from trusbot.sim.injection import AdsHmi
    plc, homed = slow
    target = _disc_move(homed.read_joints(), 3.0)  # 1.9 s here
    plc.table.set(name("aTargetPos"), list(target))  # as the HMI would have written it
    port = int(plc.url.rsplit(":", 1)[1])
    with AdsHmi("127.0.0.1", port, "127.0.0.1.1.1") as hmi:
        cmd_id = hmi.read_udint(name("nCmdId")) + 1
        hmi.write_udint(name("nCmdWord"), int(Command.MOVE))
        hmi.write_udint(name("nCmdId"), cmd_id)
    wait_until(lambda: homed.fault is not None, 3.0, "the driver saw the foreign command")
    assert f"command {cmd_id} (MOVE) that trusbot did not send" in homed.fault
    wait_until(lambda: not plc.robot.is_moving(), 3.0, "stopped")
    assert abs(plc.robot.read_joints()[2] - target[2]) > 0.05


@pytest.mark.parametrize("plc_kind", ["python"])  # a lie served by the device, below either PLC program
def test_a_frozen_needle_encoder_during_homing_is_a_fault(slow):
    plc, r = slow
    r.frozen_s = 0.15
    q = r.read_joints()
    q[7] = 20.0
    r.move_joints(q)
    plc.inject("encoder_frozen")
    with pytest.raises(ReadingFault, match=r"no encoder has changed .* \(homing"):
        r.home()  # the needle retracts first, alone: its encoder is the only one that should change
    wait_until(lambda: not plc.robot.is_moving(), 3.0, "stopped")
    assert not r.homed and plc.robot.read_joints()[7] > 1.0


def test_an_emergency_stop_asked_while_the_link_is_down_is_obeyed_when_it_is_back(plc, homed):
    plc.inject("link_drop", refuse_s=0.3)
    with pytest.raises(DriverLinkError):
        wait_until(lambda: homed.read_joints() is None, 10.0, "the read that meets the dropped link")
    with pytest.raises(DriverLinkError):
        homed.emergency_stop()
    assert homed.estop_latched  # the driver's request stands
    wait_until(lambda: plc.table.get(name("bEStopLatched")), 10.0, "the PLC latched the emergency stop")


def test_a_stop_asked_while_the_link_is_down_is_sent_when_it_is_back(plc, homed):
    plc.inject("link_drop", refuse_s=0.3)
    with pytest.raises(DriverLinkError):
        wait_until(lambda: homed.read_joints() is None, 10.0, "the read that meets the dropped link")
    with pytest.raises(DriverLinkError):
        homed.stop()
    wait_until(lambda: plc.table.get(name("nCmdWord")) == Command.STOP
               and plc.table.get(name("nAckId")) == plc.table.get(name("nCmdId")), 10.0, "the STOP taken")


def test_an_unexpected_refusal_of_the_axes_is_an_error_not_a_dead_plc_task(plc_kind, plc, homed, monkeypatch):
    """Before: an exception of the twin's axes other than the interlocks ended the PLC task's thread
    (the Python PLC's through move_joints, the ST PLC's NC through drive_to)."""
    def refuse(*a, **k):
        raise MoveNotArrivedError("the last move ended short", cause="test")
    monkeypatch.setattr(plc.robot, "move_joints" if plc_kind == "python" else "drive_to", refuse)
    with pytest.raises(HardwareFault, match="error 3 DRIVE_FAULT.*(the axes refused the move|faulted during the move)"):
        homed.move_joints(_disc_move(homed.read_joints()))
    c0 = plc.cycles
    wait_until(lambda: plc.cycles > c0 + 5, 3.0, "the PLC task still cycling")
