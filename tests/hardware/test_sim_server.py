"""The simulator as one object: PLC + tracker stream of one twin, faults by API and schedule."""


import re

import numpy as np

import pytest

pytest.importorskip("pyads")

from trusbot.collect import CollectError, CollectOptions, collect_stage, stage_protocol_named
from trusbot.drivers.ads import AdsRobot
from trusbot.errors import ConfigError, HardwareFault
from trusbot.io.measurements import read_stage_csv
from trusbot.sim import SimServer, parse_injection
from trusbot.trackers.igtl import IgtlTracker
from trusbot.twin import VirtualRobot, WallClock
from waiting import wait_until

OPTIONS = CollectOptions(settle_s=0.0, samples=2, retries=1, sample_timeout_s=0.3)


@pytest.fixture
def sim(plc_kind):
    with SimServer(VirtualRobot(rng=9, scenario="ideal", clock=WallClock(speed=50.0)), rate_hz=100, plc=plc_kind,
                   watchdog_timeout_s=3.0) as s:
        yield s


def test_marker_out_of_view_stops_collection_with_a_valid_file(sim, tmp_path):
    protocol, tag = stage_protocol_named("radial")
    out = tmp_path / "top.csv"
    robot, tracker = AdsRobot(sim.ads_url), IgtlTracker(sim.igtl_url)
    try:
        def hide_after_three(done, total):
            if done == 3:
                sim.inject("out_of_view", "top")
        with pytest.raises(CollectError, match=r"top pose 3: .*'top'.*out of view"):
            collect_stage(robot, tracker, "top", protocol, out, protocol_tag=tag, options=OPTIONS,
                          progress=hide_after_three)
        assert len(read_stage_csv(out, min_rows=3)) == 3
        sim.inject("in_view")

        def stop_after_six(done, total):
            if done == 6:
                raise KeyboardInterrupt
        with pytest.raises(KeyboardInterrupt):
            collect_stage(robot, tracker, "top", protocol, out, protocol_tag=tag, resume=True, options=OPTIONS,
                          progress=stop_after_six)
        assert read_stage_csv(out, min_rows=6).extra["pose"] == [str(i) for i in range(6)]
    finally:
        tracker.close()
        robot.close()


def test_scheduled_drive_fault(sim):
    with AdsRobot(sim.ads_url) as robot:
        robot.home()
        sim.schedule(parse_injection("drive_fault@0.05:4"))
        wait_until(lambda: "drive_fault" in sim.plc.pending_faults(), 3.0, "the drive fault armed")  # 0.05 s from now
        q = robot.read_joints()
        q[2:4] += 2.0  # 2.5 s of twin time: 50 ms here
        with pytest.raises(HardwareFault, match=r"axis 4 \(theta_t2_rad\)"):
            robot.move_joints(q)


@pytest.mark.parametrize("plc_kind", ["python"])  # the server parses them before any PLC
@pytest.mark.parametrize("text, match", [("meltdown", "FAULT one of"), ("drive_fault:9", "axis 1..8"),
                                         ("out_of_view:nose", "a tool"), ("link_drop:x", "seconds")])
def test_bad_injections(sim, text, match):
    with pytest.raises(ConfigError, match=match):
        sim.schedule(parse_injection(text))


def test_assembly_collection_over_ads_and_openigtlink(sim, tmp_path):
    from trusbot.collect import assembly_protocol_named, collect_assembly
    from trusbot.io.measurements import read_assembly_csv
    from trusbot.protocols import AssemblyProtocol
    full, tag = assembly_protocol_named("verification")
    protocol = AssemblyProtocol(full.top_points[:6], full.bottom_points[:6],
                                {k: v[:6] for k, v in full.labels.items()})
    with AdsRobot(sim.ads_url) as robot, IgtlTracker(sim.igtl_url) as tracker:
        res = collect_assembly(robot, tracker, protocol, tmp_path / "v.csv", protocol_tag=tag, options=OPTIONS)
    data = read_assembly_csv(tmp_path / "v.csv")
    assert res.complete and data.extra["protocol"] == ["verification"] * 6
    distance = sim.robot.geometry.needle.tip_distance_mm
    assert abs(float(np.linalg.norm(data.tip_mm - data.ins_mm, axis=1).mean()) - distance) < 0.05


# ---------------------------------------------------------------- issue 19: the lying PLC's faults, parsed strictly
@pytest.mark.parametrize("text", ["panel_stop", "panel_stop:2", "hmi_stop:1", "done_early:3", "moving_flag_late",
                                  "moving_flag_late:40", "encoder_nan", "encoder_inf:theta_t1_rad",
                                  "encoder_negative:8",
                                  "encoder_frozen:needle_insertion_mm", "ack_never", "done_never", "done_never:nan",
                                  "done_never:huge", "done_never:negative", "link_drop@2.5:1", "drive_fault@0:3"])
def test_every_documented_injection_parses(text):
    from trusbot.sim.server import ALL_FAULTS
    inj = parse_injection(text)
    assert inj.fault in ALL_FAULTS


@pytest.mark.parametrize("text, match", [
    ("link_drop:nan", "not a plain number"), ("link_drop:inf", "not a plain number"),
    ("link_drop:-1", "not a plain number"), ("link_drop:1e9", "not a plain number"),
    ("link_drop:0", r"outside \(0, 3600\]"), ("link_drop@nan", "not a plain number"),
    ("link_drop@1_000", "not a plain number"), ("panel_stop:0", "move number"), ("hmi_stop:1_000", "move number"),
    ("moving_flag_late:x", "not a plain number"), ("encoder_nan:nose", "axis 'nose'"),
    ("encoder_nan:9", "axis '9'"), ("done_never:zero", "one of nan, huge, negative"),
    ("ack_never:3", "takes no argument"), ("plc_watchdog_stale:1", "takes no argument"),
    ("drive_fault:03", "axis 1..8"),
])
def test_bad_injection_arguments_are_refused(text, match):
    with pytest.raises(ConfigError, match=match):
        parse_injection(text)


def test_sim_cli_refuses_a_bad_injection_argument_exit_2():
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "trusbot", "sim", "--ads-port", "0", "--igtl-port", "0",
                        "--inject", "link_drop:nan"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "link_drop:nan" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_a_fresh_collection_refuses_a_plc_whose_watchdog_is_stale(sim, tmp_path):
    """Before: a fresh `collect --resume` saw no fault for a second and moved 9-10 poses."""
    protocol, tag = stage_protocol_named("radial")
    sim.plc.home_at_once()
    sim.inject("plc_watchdog_stale")
    q = sim.robot.read_joints()
    with AdsRobot(sim.ads_url, watchdog_timeout_s=0.3) as robot, IgtlTracker(sim.igtl_url) as tracker, \
            pytest.raises(ConfigError, match="watchdog counter stood still.*--reset"):
        collect_stage(robot, tracker, "top", protocol, tmp_path / "top.csv", protocol_tag=tag, options=OPTIONS)
    np.testing.assert_array_equal(sim.robot.read_joints(), q)


@pytest.mark.parametrize("text, match", [("encoder_nan:needle_insertion_mm", "needle_insertion_mm = nan"),
                                         ("encoder_negative:8", "needle_insertion_mm = -1 mm"),
                                         ("encoder_inf@0.01", "needle_insertion_mm = inf")])
def test_encoder_injections_through_the_server(sim, text, match):
    with AdsRobot(sim.ads_url, watchdog_timeout_s=3.0) as robot:
        sim.schedule(parse_injection(text))
        wait_until(lambda: robot.fault is not None, 3.0, "the driver saw the encoder")
        assert re.search(match, robot.fault), robot.fault


def test_an_hmi_stop_through_the_server_ends_the_first_move_after_homing(sim):
    from trusbot.errors import MoveNotArrivedError
    with AdsRobot(sim.ads_url, watchdog_timeout_s=3.0) as robot:
        sim.schedule(parse_injection("hmi_stop:2"))
        robot.home()
        q = robot.read_joints()
        q[2:4] += 0.2
        robot.move_joints(q)  # the first move after homing arrives
        sim.robot.clock.speed = 5.0
        q[2:4] += 3.0  # 3.75 s of twin time, 0.75 s here (at 50x 75 ms: a loaded machine let it end
                       # before the HMI's STOP, written from its own thread and connection, came)
        with pytest.raises(MoveNotArrivedError, match="STOP"):
            robot.move_joints(q)  # the second is stopped half-way
