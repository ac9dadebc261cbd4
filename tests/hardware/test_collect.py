"""collect on the in-process twin: per-pose measurement, retries, durable rows, resume."""

import numpy as np
import pytest

from trusbot.collect import (CollectError, CollectOptions, assembly_protocol_named, collect_assembly,
                             collect_stage, stage_protocol_named)
from trusbot.errors import ConfigError, DataFileError, TrackerError
from trusbot.io.measurements import read_assembly_csv, read_stage_csv
from trusbot.io.table import read_table
from trusbot.trackers.twin import TwinTracker
from trusbot.protocols import AssemblyProtocol, single_stage_protocol
from trusbot.twin.robot import VirtualRobot

FAST = CollectOptions(settle_s=0.0, samples=3, max_scatter_mm=0.2, retries=2)
PROTOCOL = single_stage_protocol(traces=3, points=4, repetitions=1)  # 12 poses


class Flaky:
    """A tracker that fails on chosen calls (missing, scattered) or interrupts the run."""

    def __init__(self, inner, *, missing=(), scattered=(), interrupt_at=None):
        self.inner, self.calls = inner, 0
        self.missing, self.scattered, self.interrupt_at = set(missing), set(scattered), interrupt_at

    def sample(self, tool, n, *, timeout_s=1.0):
        self.calls += 1
        if self.calls == self.interrupt_at:
            raise KeyboardInterrupt
        if self.calls in self.missing:
            raise TrackerError("tool out of view")
        x = self.inner.sample(tool, n, timeout_s=timeout_s)
        if self.calls in self.scattered:
            x = x.copy()
            x[0] += 1.0
        return x

    def close(self):
        pass


def _run(robot, tracker, out, **kw):
    return collect_stage(robot, tracker, "top", PROTOCOL, out, protocol_tag="radial-12",
                         options=kw.pop("options", FAST), **kw)


def test_collects_every_pose_with_tags(tmp_path):
    robot = VirtualRobot(rng=1)
    out = tmp_path / "top.csv"
    res = _run(robot, TwinTracker(robot), out)
    assert res.complete and res.taken == 12 and res.rejected == 0
    data = read_stage_csv(out)
    assert data.extra["stage"] == ["top"] * 12 and data.extra["protocol"] == ["radial-12"] * 12
    assert data.extra["pose"] == [str(i) for i in range(12)]
    assert data.extra["trace"][:4] == ["0"] * 4
    # the joints are the encoders' at the commanded pose, within one count
    commanded = PROTOCOL.commanded_joints()
    assert np.all(np.abs(data.joints - commanded) <= robot.drive.resolution()[2] * 1.01)


def test_missing_and_scattered_readings_are_taken_again(tmp_path):
    robot = VirtualRobot(rng=1)
    tracker = Flaky(TwinTracker(robot), missing={2}, scattered={5, 6})
    res = _run(robot, tracker, tmp_path / "top.csv")
    assert res.complete and res.rejected == 3
    t = read_table(tmp_path / "top.csv", ("scatter_mm",))
    assert t.numbers["scatter_mm"].max() <= FAST.max_scatter_mm


def test_a_pose_that_never_reads_stops_with_a_valid_file(tmp_path):
    robot = VirtualRobot(rng=1)
    tracker = Flaky(TwinTracker(robot), missing={4, 5, 6})
    with pytest.raises(CollectError, match=r"top pose 3: no usable tracker reading after 3 tries"):
        _run(robot, tracker, tmp_path / "top.csv")
    assert len(read_stage_csv(tmp_path / "top.csv", min_rows=3)) == 3


def test_interrupted_then_resumed_loses_and_repeats_no_pose(tmp_path):
    out = tmp_path / "top.csv"
    robot = VirtualRobot(rng=1)
    with pytest.raises(KeyboardInterrupt):
        _run(robot, Flaky(TwinTracker(robot), interrupt_at=6), out)
    assert len(read_stage_csv(out, min_rows=5)) == 5
    res = _run(robot, TwinTracker(robot), out, resume=True)
    assert (res.done_before, res.taken) == (5, 7)
    data = read_stage_csv(out)
    assert data.extra["pose"] == [str(i) for i in range(12)]
    reference = VirtualRobot(rng=1)
    _run(reference, TwinTracker(reference), tmp_path / "ref.csv")
    np.testing.assert_allclose(data.joints, read_stage_csv(tmp_path / "ref.csv").joints, atol=1e-9)


def test_resume_of_a_complete_file_does_nothing(tmp_path):
    robot = VirtualRobot(rng=1)
    _run(robot, TwinTracker(robot), tmp_path / "top.csv")
    res = _run(robot, TwinTracker(robot), tmp_path / "top.csv", resume=True)
    assert res.taken == 0 and res.complete


def test_a_torn_last_row_is_dropped_and_taken_again(tmp_path):
    out = tmp_path / "top.csv"
    robot = VirtualRobot(rng=1)
    with pytest.raises(KeyboardInterrupt):
        _run(robot, Flaky(TwinTracker(robot), interrupt_at=4), out)
    with open(out, "a") as f:
        f.write("1.0,2.0,3")  # a crash in the middle of a row
    res = _run(robot, TwinTracker(robot), out, resume=True)
    assert res.done_before == 3 and len(read_stage_csv(out)) == 12


def test_existing_file_is_not_overwritten(tmp_path):
    out = tmp_path / "top.csv"
    out.write_text("keep me\n")
    robot = VirtualRobot(rng=1)
    with pytest.raises(ConfigError, match="exists: --resume continues it"):
        _run(robot, TwinTracker(robot), out)
    assert out.read_text() == "keep me\n"


def test_resume_refuses_another_stage_or_protocol(tmp_path):
    out = tmp_path / "top.csv"
    robot = VirtualRobot(rng=1)
    with pytest.raises(KeyboardInterrupt):
        _run(robot, Flaky(TwinTracker(robot), interrupt_at=3), out)
    with pytest.raises(DataFileError, match="tag line says kind=stage stage=top protocol=radial-12, "
                                            "this run collects kind=stage stage=top protocol=other"):
        collect_stage(robot, TwinTracker(robot), "top", PROTOCOL, out, protocol_tag="other",
                      resume=True, options=FAST)
    with pytest.raises(DataFileError, match="its tag line says kind=stage stage=top .*, "
                                            "this run collects kind=stage stage=bottom"):
        collect_stage(robot, TwinTracker(robot), "bottom", PROTOCOL, out, protocol_tag="radial-12",
                      resume=True, options=FAST)


def test_a_faulted_robot_is_reset_only_when_asked(tmp_path):
    robot = VirtualRobot(rng=1)
    robot.home()
    robot.inject_fault("drive 3")
    with pytest.raises(ConfigError, match="drive 3.*--reset"):
        _run(robot, TwinTracker(robot), tmp_path / "a.csv")
    assert _run(robot, TwinTracker(robot), tmp_path / "b.csv", reset=True).complete


def test_assembly_collection(tmp_path):
    robot = VirtualRobot(rng=2)
    full, tag = assembly_protocol_named("pairs")
    protocol = AssemblyProtocol(full.top_points[:8], full.bottom_points[:8],
                                {k: v[:8] for k, v in full.labels.items()})
    res = collect_assembly(robot, TwinTracker(robot), protocol, tmp_path / "asm.csv", protocol_tag=tag,
                           options=FAST)
    data = read_assembly_csv(tmp_path / "asm.csv")
    assert res.complete and len(data) == 8 and data.extra["stage"] == ["assembly"] * 8
    # the needle readings are T2 and the point tip_distance beyond it
    dist = np.linalg.norm(data.tip_mm - data.ins_mm, axis=1)
    np.testing.assert_allclose(dist, robot.geometry.needle.tip_distance_mm, atol=0.05)


@pytest.mark.parametrize("name, match", [("pairs", "assembly protocol"), ("nope.csv", "cannot read")])
def test_protocol_names(name, match):
    with pytest.raises((ConfigError, DataFileError), match=match):
        stage_protocol_named(name)
    with pytest.raises(ConfigError, match="expected 'pairs' or 'verification'"):
        assembly_protocol_named("radial")


@pytest.mark.parametrize("kw, match", [({"samples": 0}, "samples"), ({"settle_s": -1}, "settle"),
                                       ({"max_scatter_mm": 0}, "scatter"), ({"retries": -1}, "retries")])
def test_bad_options(kw, match):
    with pytest.raises(ConfigError, match=match):
        CollectOptions(**kw)


def test_the_file_is_tagged_and_calibrate_refuses_it_for_the_other_stage(tmp_path):
    robot = VirtualRobot(rng=1)
    _run(robot, TwinTracker(robot), tmp_path / "top.csv")
    assert (tmp_path / "top.csv").read_text().splitlines()[0] == \
        "# trusbot: kind=stage stage=top protocol=radial-12"
    assert read_stage_csv(tmp_path / "top.csv", stage="top").tags["protocol"] == "radial-12"
    with pytest.raises(DataFileError, match="measurements of the top stage"):
        read_stage_csv(tmp_path / "top.csv", stage="bottom")


def test_a_resumed_collection_does_not_home_a_robot_that_is_not_homed(tmp_path):
    """Before: --resume homed a robot that had been reset after a fault and moved on by itself."""
    out = tmp_path / "top.csv"
    robot = VirtualRobot(rng=1)
    with pytest.raises(KeyboardInterrupt):
        _run(robot, Flaky(TwinTracker(robot), interrupt_at=4), out)
    robot.inject_fault("drive 3")
    robot.reset()  # someone cleared the fault: not homed now
    q = robot.read_joints()
    with pytest.raises(ConfigError, match="not homed: a resumed collection does not home it by itself.*--reset"):
        _run(robot, TwinTracker(robot), out, resume=True)
    np.testing.assert_array_equal(robot.read_joints(), q)  # nothing moved
    assert _run(robot, TwinTracker(robot), out, resume=True, reset=True).complete


def test_a_link_planted_at_the_temporary_name_does_not_overwrite_an_input(tmp_path):
    # the new file used to be written through ".top.csv.tmp", opened with open(..., "w"):
    # a link planted there was followed, and the input it pointed to overwritten
    calibration = tmp_path / "calibration.json"
    calibration.write_text('{"an input": 1}\n', encoding="utf-8")
    (tmp_path / ".top.csv.tmp").symlink_to(calibration)
    robot = VirtualRobot(rng=1)
    res = _run(robot, TwinTracker(robot), tmp_path / "top.csv")
    assert res.complete
    assert calibration.read_text(encoding="utf-8") == '{"an input": 1}\n'
    assert not (tmp_path / "top.csv").is_symlink() and len(read_stage_csv(tmp_path / "top.csv")) == 12
