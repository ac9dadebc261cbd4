"""The drawing is the kinematics: artist data read back equal the model's points."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mpl_toolkits.mplot3d.art3d import Line3D

from trusbot.errors import TrusbotError
from trusbot.kinematics import (LINKAGE_LINKS, base_to_sagittal, positioner_linkage, robot_fk,
                                sagittal_off_plane, transverse_off_plane)
from trusbot.params import STAGE_NAMES, Calibration, RobotGeometry
from trusbot.planning import plan
from trusbot.viz import robot_figure, robot_scene, save_figure, workspace_scene
from trusbot.workspace import max_tilt_rad

GEOMETRY = RobotGeometry()
CAL = Calibration.paper_table5()


@pytest.fixture(scope="module")
def poses():
    home = np.array([0.0, 0.0, np.radians(70), np.radians(110), np.radians(70), np.radians(110), 0, 0])
    return np.stack([home, plan([5.0, -3.0, -200.0], entry=[2.0, 3.0, -140.0], calibration=CAL).joints])


def _lines(fig):
    ax = fig.axes[0]
    return {ln.get_gid(): ln for ln in ax.get_children() if isinstance(ln, Line3D) and ln.get_gid()}


def test_drawn_links_are_the_linkage_points(poses):
    fig, _ = robot_figure(poses, GEOMETRY, CAL, pose_labels=["home", "planned"])
    lines = _lines(fig)
    for i, q in enumerate(poses):
        linkage = positioner_linkage(q[2:6], GEOMETRY, CAL)
        for stage in STAGE_NAMES:
            for a, b in LINKAGE_LINKS:
                xyz = np.array(lines[f"pose{i}/{stage}/{a}{b}"].get_data_3d()).T
                assert xyz.shape == (2, 3)
                np.testing.assert_allclose(xyz[0], linkage[stage][a], atol=1e-9, rtol=0)
                np.testing.assert_allclose(xyz[1], linkage[stage][b], atol=1e-9, rtol=0)
            circle = np.array(lines[f"pose{i}/{stage}/circle"].get_data_3d()).T
            radius = np.linalg.norm(circle - linkage[stage]["O"], axis=1)
            np.testing.assert_allclose(radius, GEOMETRY.stage(stage).r_mm + CAL.stage(stage).dr, atol=1e-9)
        pose = robot_fk(q, GEOMETRY, CAL)
        driver = np.array(lines[f"pose{i}/needle_driver"].get_data_3d()).T
        needle = np.array(lines[f"pose{i}/needle"].get_data_3d()).T
        np.testing.assert_allclose(driver, np.stack([pose.t1_mm, pose.t2_mm]), atol=1e-9, rtol=0)
        np.testing.assert_allclose(needle, np.stack([pose.t2_mm, pose.needle_tip_mm]), atol=1e-9, rtol=0)


def test_planned_tip_is_drawn_on_the_target(poses):
    p = plan([5.0, -3.0, -200.0], entry=[2.0, 3.0, -140.0], calibration=CAL)
    fig, _ = robot_figure(p.joints, GEOMETRY, CAL, target_mm=p.target_mm,
                          path_mm=np.stack([p.t1_mm, p.target_mm]), insertion_point_mm=p.insertion_point_mm)
    lines = _lines(fig)
    tip = np.array(lines["pose0/needle"].get_data_3d()).T[1]
    target = np.array(lines["target"].get_data_3d()).T[0]
    np.testing.assert_allclose(tip, target, atol=1e-9)


def test_image_planes_lie_in_the_probe_planes(poses):
    q = poses[1]
    scene = robot_scene(q, GEOMETRY, CAL)
    off = sagittal_off_plane(scene.sagittal, q[0], q[1], GEOMETRY.probe)
    np.testing.assert_allclose(off, 0.0, atol=1e-9)
    off = transverse_off_plane(scene.transverse, q[0], q[1], GEOMETRY.probe)
    np.testing.assert_allclose(off, 0.0, atol=1e-9)
    # the planned target is inside the drawn sagittal field of view
    u, v = base_to_sagittal(plan([5.0, -3.0, -200.0], entry=[2.0, 3.0, -140.0], calibration=CAL).target_mm,
                               q[0], q[1], GEOMETRY.probe)
    us, vs = base_to_sagittal(scene.sagittal, q[0], q[1], GEOMETRY.probe).T
    assert us.min() <= u <= us.max() and vs.min() <= v <= vs.max()


def test_workspace_cone_is_the_largest_tilt():
    ws = workspace_scene(GEOMETRY, [10.0, 5.0])
    rel = ws.cone_rim - ws.apex_mm
    tilt = np.arctan(np.hypot(rel[:, 0], rel[:, 1]) / -rel[:, 2])
    lean = np.arctan2(-rel[:, 1], -rel[:, 0])  # the needle's upper end leans the other way
    expected = np.fmin(max_tilt_rad(np.broadcast_to([10.0, 5.0], (len(lean), 2)), lean, GEOMETRY),
                       GEOMETRY.max_tilt_rad)
    np.testing.assert_allclose(tilt, expected, atol=1e-9)
    assert ws.reach_diameter_mm == pytest.approx(69.79, abs=0.01)


def test_equal_axis_scaling(poses):
    fig, _ = robot_figure(poses, GEOMETRY, workspace=True)
    ax = fig.axes[0]
    ranges = np.array([np.ptp(ax.get_xlim()), np.ptp(ax.get_ylim()), np.ptp(ax.get_zlim())])
    # the stored box aspect is in display order (y is the vertical axis): back to (x, y, z)
    box = np.array(ax._roll_to_vertical(ax.get_box_aspect()))
    np.testing.assert_allclose(box / box[0], ranges / ranges[0], rtol=1e-9)


def test_legend_outside_the_axes(poses, tmp_path):
    fig, _ = robot_figure(poses, GEOMETRY, workspace=True)
    save_figure(fig, tmp_path / "r.png")
    renderer = fig.canvas.get_renderer()
    legend = fig.legends[0].get_window_extent(renderer)
    axes = fig.axes[0].get_window_extent(renderer)
    assert legend.x0 >= axes.x1 - 1.0
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any("pose 0" in t for t in labels) and any("reachable cone" in t for t in labels)


def test_bad_joint_shape():
    with pytest.raises(ValueError, match=r"\(8,\) or \(N, 8\)"):
        robot_figure(np.zeros(7))


def test_save_rejects_unknown_suffix(tmp_path, poses):
    fig, _ = robot_figure(poses[0])
    with pytest.raises(TrusbotError, match="'.jpgx'"):
        save_figure(fig, tmp_path / "x.jpgx")
    assert list(tmp_path.iterdir()) == []


def test_save_is_atomic(tmp_path, poses, monkeypatch):
    out = tmp_path / "robot.png"
    out.write_bytes(b"old figure")
    fig, _ = robot_figure(poses[0])

    def broken_draw(*args, **kwargs):
        raise RuntimeError("renderer died half-way")

    monkeypatch.setattr(fig, "draw", broken_draw)
    with pytest.raises(RuntimeError):
        save_figure(fig, out)
    assert out.read_bytes() == b"old figure"
    assert [p.name for p in tmp_path.iterdir()] == ["robot.png"]
    monkeypatch.undo()
    save_figure(fig, out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["robot.png"]


def test_renders_headless_without_pyplot(tmp_path):
    code = ("import sys, numpy as np\n"
            "from trusbot.viz import robot_figure, save_figure\n"
            "q = np.zeros(8); q[2:6] = np.radians([-15, 15, -15, 15]); q[7] = 50.0\n"
            f"save_figure(robot_figure(q, workspace=True)[0], {str(tmp_path / 'h.png')!r})\n"
            "assert 'matplotlib.pyplot' not in sys.modules, 'viz imported pyplot'\n")
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MPLBACKEND"] = "Agg"
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=120)
    assert Path(tmp_path / "h.png").read_bytes()[:4] == b"\x89PNG"
