"""``serve --record``: the session's joints logged by a recording driver, played back by ``view``."""

import json

import numpy as np
from PIL import Image

from trusbot.params import Calibration
from trusbot.planning import plan
from trusbot.twin import VirtualRobot
from trusbot.viz.motion import JointRecorder, motion_from_log, record_insertion


def test_recorder_logs_the_insertion_as_the_twin_moves():
    twin = VirtualRobot(truth=Calibration(), scenario="ideal", rng=2)
    rec = JointRecorder(twin, min_interval_s=0.5, clock=lambda: twin.time_s)
    assert len(rec.motion()) == 0
    rec.home()
    target = plan([3.0, 2.0, -195.0]).joints
    sampled = record_insertion(rec, target, max_frames=40)  # drives it through the recorder
    m = rec.motion()
    assert rec.homed and rec.geometry is twin.geometry  # the rest passes through
    assert m.step[0] == "home" and {"align", "insert"} <= set(m.step)
    assert np.all(np.diff(m.time_s) >= 0)
    np.testing.assert_array_equal(m.joints[-1], sampled.joints[-1])
    # the needle is out whenever probe or positioner move
    align = np.array([s == "align" for s in m.step])
    assert np.all(m.joints[align, 7] == 0.0)
    back = motion_from_log(json.loads(json.dumps(m.to_dict())))
    np.testing.assert_array_equal(back.joints, m.joints)


def test_recorder_is_bounded():
    twin = VirtualRobot(truth=Calibration(), scenario="ideal")
    rec = JointRecorder(twin, min_interval_s=0.0, max_samples=5, clock=lambda: twin.time_s)
    rec.home()
    for _ in range(20):
        rec.read_joints()
    assert len(rec.motion()) == 5


def test_serve_record_writes_a_log_view_plays_back(tmp_path, monkeypatch, capsys):
    import signal

    import trusbot.igtl
    from trusbot.cli import main
    target = plan([3.0, 2.0, -195.0]).joints

    class FakeServer:
        port = 1

        def __init__(self, controller, host, port, **kwargs):
            self.robot = controller.robot

        def start(self):
            return self

        def request_stop(self):
            pass

        def serve_forever(self):  # a session: home, then the insertion, polled as the server does
            import time

            from trusbot.safety import insert_holding, insertion_steps
            self.robot.home()
            for name, q in insertion_steps(self.robot.read_joints(), target):
                if name == "insert":
                    q = insert_holding(self.robot.read_joints(), q)
                self.robot.move_joints(q, wait=False)
                while self.robot.is_moving():
                    time.sleep(0.01)

    monkeypatch.setattr(trusbot.igtl, "BRPServer", FakeServer)
    monkeypatch.setattr(signal, "signal", lambda *a: None)
    folder = tmp_path / "session"
    assert main(["serve", "--speed", "100", "--record", str(folder)]) == 0
    log = folder / "joint_log.json"
    assert "joint samples" in capsys.readouterr().err
    m = motion_from_log(json.loads(log.read_text()))
    assert np.max(np.abs(m.joints[-1] - target)) < 1e-3
    gif = tmp_path / "session.gif"
    assert main(["view", "--log", str(log), "--out", str(gif), "--max-frames", "10"]) == 0
    with Image.open(gif) as im:
        assert 2 <= im.n_frames <= 10
    # a file where the folder should be: refused before serving
    (tmp_path / "file").write_text("x")
    assert main(["serve", "--record", str(tmp_path / "file")]) == 2
