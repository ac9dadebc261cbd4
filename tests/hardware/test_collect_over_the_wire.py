"""``trusbot sim`` + ``trusbot collect`` over ADS and OpenIGTLink, killed and resumed, then calibrated.

All processes on loopback with free ports; every wait is on a condition with a bound.
"""

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("pyads")

from trusbot.calibration.calibrate import calibrate_stage
from trusbot.drivers.ads import AdsRobot
from trusbot.drivers.plc_interface import FAULT_WATCHDOG_BIT
from trusbot.collect import CollectOptions, collect_stage, stage_protocol_named
from trusbot.io.measurements import read_stage_csv
from trusbot.trackers.twin import TwinTracker
from trusbot.twin.robot import VirtualRobot
from waiting import wait_until

CLI = [sys.executable, "-m", "trusbot"]
SEED = 7


def _rows(path):
    try:
        with open(path) as f:
            return max(0, sum(1 for line in f if not line.startswith("#")) - 1)  # tag line, header
    except FileNotFoundError:
        return 0


@pytest.fixture(scope="module", params=["python", "st"])
def sim(request):
    """``trusbot sim --plc python|st``: the same twin behind the Python PLC and behind plc/'s ST."""
    if request.param == "st":
        pytest.importorskip("blark")
    p = subprocess.Popen([*CLI, "sim", "--ads-port", "0", "--igtl-port", "0", "--speed", "20", "--seed",
                          str(SEED), "--scenario", "ideal", "--rate-hz", "100", "--watchdog-s", "3",
                          "--plc", request.param],
                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        ads, igtl = p.stdout.readline().strip(), p.stdout.readline().strip()
        assert ads.startswith("ads://") and igtl.startswith("igtl://"), (ads, igtl)
        yield ads, igtl
    finally:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()


@pytest.fixture(scope="module")
def poses():
    """24 I-optimal poses: ``trusbot design-poses --stage top --n 24 --out top-24-design.csv``."""
    return Path(__file__).parent / "data" / "top-24-design.csv"


def _collect(sim, poses, out, *extra):
    ads, igtl = sim
    return [*CLI, "collect", "stage", "--stage", "top", "--robot", ads, "--tracker", igtl, "--protocol",
            str(poses), "--out", str(out), "--settle-s", "0", "--samples", "3", *extra]


def test_killed_collection_resumes_and_calibrates_as_in_process(sim, poses, tmp_path):
    out = tmp_path / "top.csv"
    p = subprocess.Popen(_collect(sim, poses, out), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        wait_until(lambda: _rows(out) >= 6 or p.poll() is not None, 60, "six poses collected")
    finally:
        p.kill()  # SIGKILL: no clean-up of any kind
        p.wait(timeout=10)
    assert p.returncode == -signal.SIGKILL, p.stderr.read()
    taken = len(read_stage_csv(out, min_rows=1))
    assert 6 <= taken < 24
    # the killed client's watchdog stands still: the PLC stops and latches a fault
    with AdsRobot(sim[0], watchdog_period_s=60) as observer:  # observes, does not count
        wait_until(lambda: observer.status().drive_fault & FAULT_WATCHDOG_BIT, 8, "the PLC's watchdog fault")
    r = subprocess.run(_collect(sim, poses, out, "--resume"), capture_output=True, text=True, timeout=90)
    assert r.returncode == 2 and "16#100" in r.stderr and "--reset" in r.stderr, r.stderr
    assert len(read_stage_csv(out, min_rows=1)) == taken  # refused before anything moved
    r = subprocess.run(_collect(sim, poses, out, "--resume", "--reset"), capture_output=True, text=True,
                       timeout=90)
    assert r.returncode == 0, r.stderr
    assert f"({24 - taken} now" in r.stderr
    wire = read_stage_csv(out)
    assert wire.extra["pose"] == [str(i) for i in range(24)]  # none lost, none repeated

    # the same protocol on the in-process twin of the same seed
    twin = VirtualRobot(rng=SEED, scenario="ideal")
    protocol, tag = stage_protocol_named(str(poses))
    collect_stage(twin, TwinTracker(twin), "top", protocol, tmp_path / "ref.csv", protocol_tag=tag,
                  options=CollectOptions(settle_s=0, samples=3))
    ref = read_stage_csv(tmp_path / "ref.csv")
    a = calibrate_stage(wire, "lm")
    b = calibrate_stage(ref, "lm")
    assert a.average_error_mm < 0.03 and b.average_error_mm < 0.03
    assert abs(a.average_error_mm - b.average_error_mm) < 0.01
    truth = twin.true_calibration.top
    for what, result in (("wire", a), ("in-process", b)):  # both find the twin's true errors, within
        for k, v in result.parameters.as_dict().items():  # their standard deviations
            err = v - getattr(truth, k)
            assert abs(err) < 4 * result.std[k] + 1e-4, (f"{what} {k}: error {err:.3g}, sd {result.std[k]:.3g}, "
                                                           f"{taken} poses before the kill", result)
    assert a.initial_error_mm > 10 * a.average_error_mm  # there were errors to find


def test_sim_refuses_a_bad_fault_spec():
    r = subprocess.run([*CLI, "sim", "--ads-port", "0", "--igtl-port", "0", "--inject", "meltdown"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "--inject 'meltdown'" in r.stderr and "Traceback" not in r.stderr


def test_collect_with_an_unknown_robot_url_is_bad_input(tmp_path):
    r = subprocess.run([*CLI, "collect", "stage", "--stage", "top", "--robot", "ads://x", "--out",
                        str(tmp_path / "o.csv")], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "malformed" in r.stderr and not os.path.exists(tmp_path / "o.csv")


def test_sim_injects_faults_from_its_command_line(plc_kind):
    from trusbot.errors import HardwareFault, TrackerError
    from trusbot.trackers.igtl import IgtlTracker
    p = subprocess.Popen([*CLI, "sim", "--ads-port", "0", "--igtl-port", "0", "--speed", "50", "--plc", plc_kind,
                          "--inject", "homing_switch:5", "--inject", "out_of_view:top"],
                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        ads, igtl = p.stdout.readline().strip(), p.stdout.readline().strip()
        with AdsRobot(ads) as robot, pytest.raises(HardwareFault, match="theta_b1_rad switch never tripped"):
            robot.home()
        with IgtlTracker(igtl) as tracker:
            assert tracker.sample("ins", 2).shape == (2, 3)
            with pytest.raises(TrackerError, match="'top'.*out of view"):
                tracker.sample("top", 1, timeout_s=0.3)
    finally:
        p.send_signal(signal.SIGTERM)
        p.wait(timeout=10)


def test_sim_with_a_missing_truth_file_is_bad_input(tmp_path):
    r = subprocess.run([*CLI, "sim", "--ads-port", "0", "--igtl-port", "0", "--truth", str(tmp_path / "none.json")],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "none.json" in r.stderr and "Traceback" not in r.stderr


def test_a_plc_never_reached_is_named_with_its_port_and_the_ads_library_speaks_through_our_logger(tmp_path):
    """Before: four 'Socket(): connect failed' lines of the ADS library on stderr, then 'link to the
    PLC lost' for a PLC never reached; then (silenced) the library's raw lines with -v, in none of
    our log's handlers. Now stderr holds our one message; the library's lines go to the
    trusbot.ads.library logger: on stderr with -v, in --log-file always."""
    import re
    import socket
    with socket.socket() as s:  # held bound, never listening: connections are refused, and no other
        s.bind(("127.0.0.1", 0))  # test's server can take the port meanwhile (released, it could)
        url = f"ads://127.0.0.1.1.1:851@127.0.0.1:{s.getsockname()[1]}"
        args = [*CLI, "collect", "stage", "--stage", "top", "--robot", url, "--tracker", "igtl://127.0.0.1:1",
                "--out", str(tmp_path / "o.csv")]
        r = subprocess.run([*args, "--log-file", str(tmp_path / "log.txt")], capture_output=True, text=True,
                           timeout=60)
        verbose = subprocess.run([*args, "-v"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and not r.stdout, r
    assert r.stderr.splitlines() == [f"trusbot: error: cannot reach the PLC at {url}: ADS error 6 (0x6, target port "
                                     "not found)"], r.stderr  # our message alone; not "lost": never reached
    logged = (tmp_path / "log.txt").read_text()
    assert re.search(r"INFO trusbot\.ads\.library: Warning: Socket\(\): connect failed", logged), logged
    assert re.search(r"INFO trusbot\.ads\.library: Warning: Socket\(\): connect failed", verbose.stderr), verbose.stderr
    assert not re.search(r"^\S+\+0000 Warning", verbose.stderr, re.M), verbose.stderr  # none raw
    assert verbose.stderr.rstrip().endswith(f"cannot reach the PLC at {url}: ADS error 6 (0x6, target port not found)")


def test_sim_plc_st_refuses_a_geometry_its_program_does_not_hold(tmp_path):
    pytest.importorskip("blark")
    cfg = tmp_path / "g.toml"
    cfg.write_text("[top]\ndelta_min_deg = 31.0\n")
    r = subprocess.run([*CLI, "sim", "--config", str(cfg), "--plc", "st", "--ads-port", "0", "--igtl-port", "0"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "GVL_Config does not hold this robot's numbers" in r.stderr, r.stderr
    assert "fDeltaTopMin" in r.stderr and "Traceback" not in r.stderr and not r.stdout
