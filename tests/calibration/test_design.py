import numpy as np
import pytest

from trusbot import ConfigError, StageGeometry
from trusbot.calibration import calibrate_stage
from trusbot.calibration.design import candidate_joints, design_criterion, design_poses
from trusbot.cli import main
from trusbot.kinematics import stage_fk
from trusbot.twin import StageProtocol, VirtualRobot, run_stage_protocol


@pytest.mark.parametrize("criterion", ["I", "D", "A"])
def test_designed_poses_are_more_informative_than_random_poses(criterion):
    n = 30
    design = design_poses(n, criterion=criterion)
    cand = candidate_joints()
    rng = np.random.default_rng(0)
    random_values = [design_criterion(cand[rng.choice(len(cand), n)], criterion=criterion)
                     for _ in range(30)]
    assert design.value < min(random_values)
    assert design.value == pytest.approx(design_criterion(design.joints, criterion=criterion))


def test_designed_poses_respect_joint_limits():
    design = design_poses(25)
    lo, hi = StageGeometry().delta_limits_rad
    delta = design.joints[:, 1] - design.joints[:, 0]
    assert np.all((delta >= lo) & (delta <= hi))
    np.testing.assert_allclose(design.points, stage_fk(design.joints))


def test_exchange_does_not_worsen_greedy_design():
    d = design_poses(15)
    assert all(b <= a + 1e-12 for a, b in zip(d.history[14:], d.history[15:]))


def test_designed_poses_calibrate_better_than_random_on_ideal_twin():
    """Held-out RMS over the joint workspace, MAP fits, 6 robots each."""
    n = 30
    design = design_poses(n)
    cand = candidate_joints()
    rng = np.random.default_rng(1)
    held = candidate_joints(theta_step_deg=7.0, delta_step_deg=1.7)
    errs = {"design": [], "random": []}
    for seed in range(6):
        for kind in errs:
            joints = design.joints if kind == "design" else cand[rng.choice(len(cand), n)]
            robot = VirtualRobot(scenario="ideal", rng=100 + seed)
            data = run_stage_protocol(robot, "top", StageProtocol(stage_fk(joints), {}, joints=joints))
            res = calibrate_stage(data, "map")
            d = stage_fk(held, errors=res.parameters) - stage_fk(held, errors=robot.true_calibration.top)
            errs[kind].append(np.sqrt(np.mean(np.sum(d**2, -1))))
    assert np.mean(errs["design"]) < np.mean(errs["random"])


def test_design_poses_cli_writes_a_protocol_the_twin_runs(tmp_path, capsys):
    poses = tmp_path / "p.csv"
    assert main(["design-poses", "--stage", "bottom", "--n", "20", "--out", str(poses)]) == 0
    err = capsys.readouterr().err
    assert "I-criterion" in err and "288-pose radial protocol" in err
    out = tmp_path / "s.csv"
    assert main(["simulate", "stage", "--stage", "bottom", "--poses", str(poses), "--out", str(out)]) == 0
    assert main(["design-poses", "--stage", "bottom", "--evaluate", str(out), "--json"]) == 0
    import json
    doc = json.loads(capsys.readouterr().out)
    assert doc["poses"] == 20 and doc["value"] > 0 and doc["protocol_288_value"] > 0


@pytest.mark.parametrize("argv,message", [
    (["design-poses", "--stage", "top"], "needs --n"),
    (["design-poses", "--stage", "top", "--n", "5", "--sigma-mm", "0"], "--sigma-mm"),
])
def test_design_poses_cli_bad_input(argv, message, capsys):
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_design_poses_csv_carries_the_approach_and_simulate_uses_it(tmp_path):
    from trusbot.io import read_table
    poses = tmp_path / "p.csv"
    assert main(["design-poses", "--stage", "top", "--n", "8", "--approach-deg", "3", "--out", str(poses)]) == 0
    t = read_table(poses, ("theta1_rad", "theta2_rad", "approach_rad"))
    assert np.allclose(t.numbers["approach_rad"], np.radians(3.0))
    bad = tmp_path / "bad.csv"
    bad.write_text(poses.read_text().replace(repr(float(np.radians(3.0))), "-0.1", 1))
    assert main(["simulate", "stage", "--poses", str(bad), "--out", str(tmp_path / "s.csv")]) == 2
    assert not (tmp_path / "s.csv").exists()


def test_design_library_refuses_impossible_poses_and_unbounded_work():
    import numpy as np

    from trusbot.calibration.design import MAX_DESIGN_POSES, design_poses, evaluate_poses
    from trusbot.errors import ConfigError
    bad = np.array([[0.0, 0.7], [0.0, -0.5]])  # the second pose has Δ < 0
    with pytest.raises(ConfigError, match=r"pose 2 \(of 2\): Δ = θ2 − θ1 = -28.648° is outside"):
        evaluate_poses(bad)
    with pytest.raises(ConfigError, match="outside"):
        evaluate_poses(np.array([[0.0, np.nan]]))
    with pytest.raises(ConfigError, match=rf"outside \[1, {MAX_DESIGN_POSES}\]"):
        design_poses(MAX_DESIGN_POSES + 1)
    with pytest.raises(ConfigError, match=r"joint_sigma_rad = 1e\+308 rad"):
        design_poses(8, joint_sigma_rad=1e308)


def test_design_criterion_refuses_an_unknown_criterion_as_design_poses_does():
    joints = candidate_joints(StageGeometry())[:10]
    with pytest.raises(ConfigError) as by_poses:
        design_poses(5, criterion="E")
    with pytest.raises(ConfigError) as by_criterion:
        design_criterion(joints, criterion="E")
    assert str(by_criterion.value) == str(by_poses.value) == "criterion must be 'I', 'D' or 'A', not 'E'"
