import pytest

import trusbot

from trusbot.cli import main
from trusbot.io import read_assembly_csv, read_stage_csv


def test_same_seed_same_file_and_other_seed_other_file(tmp_path):
    a, b, c = (tmp_path / n for n in ("a.csv", "b.csv", "c.csv"))
    assert main(["simulate", "stage", "--stage", "bottom", "--out", str(a), "--seed", "4"]) == 0
    assert main(["simulate", "stage", "--stage", "bottom", "--out", str(b), "--seed", "4"]) == 0
    assert main(["simulate", "stage", "--stage", "bottom", "--out", str(c), "--seed", "5"]) == 0
    assert a.read_bytes() == b.read_bytes() != c.read_bytes()
    data = read_stage_csv(a)
    assert len(data) == 288 and set(data.extra) == {"trace", "point", "repetition"}


def test_simulate_assembly_calibration_and_verification(tmp_path):
    out = tmp_path / "a.csv"
    assert main(["simulate", "assembly", "--out", str(out), "--scenario", "ideal"]) == 0
    assert len(read_assembly_csv(out)) == 141
    assert main(["simulate", "assembly", "--protocol", "verification", "--out", str(out)]) == 0
    assert len(read_assembly_csv(out)) == 100


@pytest.mark.parametrize("argv,message", [
    (["--noise-mm", "nan"], "argument --noise-mm: nan is outside [0, 10] mm"),
    (["--truth", "/nonexistent.json"], "cannot read"),
    (["--scenario", "real"], "invalid choice"),
])
def test_simulate_bad_options_exit_2_and_write_nothing(tmp_path, capsys, argv, message):
    out = tmp_path / "s.csv"
    assert main(["simulate", "stage", "--out", str(out), *argv]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_simulate_into_missing_folder_exit_2(tmp_path, capsys):
    assert main(["simulate", "stage", "--out", str(tmp_path / "no" / "s.csv")]) == 2
    assert "does not exist" in capsys.readouterr().err


@pytest.mark.parametrize("argv,experiment", [
    (["stage", "--stage", "bottom"], "stage bottom"),
    (["assembly", "--protocol", "verification"], "assembly verification"),
])
def test_simulate_files_are_reproduced_by_the_library(tmp_path, argv, experiment):
    from trusbot.io import write_assembly_csv, write_stage_csv
    from trusbot.protocols import single_stage_protocol, verification_protocol
    from trusbot.twin import run_assembly_protocol, run_stage_protocol, simulation_twin
    cli_file, lib_file = tmp_path / "cli.csv", tmp_path / "lib.csv"
    assert main(["simulate", *argv, "--seed", "4", "--out", str(cli_file)]) == 0
    robot = simulation_twin(experiment, rng=4)
    if experiment.startswith("stage"):
        write_stage_csv(lib_file, run_stage_protocol(robot, "bottom", single_stage_protocol()))
    else:
        write_assembly_csv(lib_file, run_assembly_protocol(robot, verification_protocol()))
    # the CLI's file starts with its tag line (issue 10 item 9); the rest is the library's
    cli_lines = cli_file.read_text().splitlines()
    tag = ("# trusbot: kind=stage stage=bottom protocol=radial" if experiment.startswith("stage")
           else "# trusbot: kind=assembly protocol=verification")
    assert cli_lines[0] == tag + " source=twin scenario=paper seed=4 truth=paper_table5"
    assert cli_lines[1:] == lib_file.read_text().splitlines()


def test_each_experiment_has_its_own_streams():
    from trusbot.twin import SIMULATIONS, seeds_for
    seeds = [seeds_for(3, e) for e in SIMULATIONS]
    assert len({s.robot for s in seeds}) == len({s.tracker for s in seeds}) == len(SIMULATIONS)
    with pytest.raises(trusbot.ConfigError, match="unknown experiment 'stage middle'"):
        seeds_for(3, "stage middle")


def test_sigma_mm_sets_the_tracker_noise_and_old_noise_mm_is_the_same_flag(tmp_path):
    a, b, c = (tmp_path / n for n in ("a.csv", "b.csv", "c.csv"))
    base = ["simulate", "stage", "--scenario", "ideal", "--seed", "3", "--out"]
    assert main([*base, str(a), "--sigma-mm", "0.5"]) == 0
    assert main([*base, str(b), "--noise-mm", "0.5"]) == 0
    assert main([*base, str(c)]) == 0
    assert a.read_bytes() == b.read_bytes() != c.read_bytes()
    # the scatter follows the flag: residuals of the same poses are ~0.5 mm, not 0.015 mm
    spread = (read_stage_csv(a).xy_mm - read_stage_csv(c).xy_mm).std()
    assert 0.4 < spread < 0.6


@pytest.mark.parametrize("argv", [["simulate", "stage"], ["simulate", "assembly"], ["sim"],
                                  ["design-poses"]])
def test_every_tracker_sigma_flag_is_sigma_mm_with_the_same_help(capsys, argv):
    assert main([*argv, "--help"]) == 0
    shown = " ".join(capsys.readouterr().out.split())
    assert "--sigma-mm" in shown and "tracker σ per axis (mm" in shown
    assert "--noise-mm" not in shown  # the old name is accepted but not offered


#: A geometry with 26 mm of reach (lengths 0.81 x the design's): it still meets the insertion
#: circle (50 mm) and depth, so every simulate must run on it (the protocols designed for the
#: design's 34.9 mm exited 3: the radial protocol's 32 mm, the needle poses' 27 mm top-stage points)
SMALL_REACH = """[top]
r_mm = 54.5
d1_mm = 24.1
d2_mm = 36.4
[bottom]
r_mm = 54.5
d1_mm = 24.1
d2_mm = 36.4
"""


def test_every_simulate_runs_on_a_smaller_reach_geometry_workspace_calls_compliant(tmp_path, capsys):
    import json
    config = tmp_path / "small.toml"
    config.write_text(SMALL_REACH)
    assert main(["workspace", "--config", str(config), "--json"]) == 0
    met = {r["name"]: r["met"] for r in json.loads(capsys.readouterr().out)["requirements"]}
    assert met["insertion_circle"] and met["insertion_depth"]
    runs = (["stage", "--stage", "top"], ["stage", "--stage", "bottom"], ["assembly"],
            ["assembly", "--protocol", "verification"], ["needle"], ["probe"], ["fiducials"])
    for k, kind in enumerate(runs):
        out = tmp_path / f"{k}.csv"
        assert main(["simulate", "--config", str(config), *kind, "--out", str(out)]) == 0, kind
        assert out.exists()
