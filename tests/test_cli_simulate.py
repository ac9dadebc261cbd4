import pytest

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
    (["--noise-mm", "nan"], "--noise-mm nan must be a finite number"),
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
