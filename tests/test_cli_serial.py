"""``simulate probe|needle`` and ``calibrate probe|needle`` on the twin's data."""

import dataclasses
import json

import pytest

from trusbot.cli import main
from trusbot.io import read_calibration, write_calibration
from trusbot.params import Calibration, NeedleErrors, ProbeErrors
from trusbot.twin.truth import twin_truth


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("serial")
    assert main(["simulate", "probe", "--out", str(d / "probe.csv"), "--scenario", "ideal", "--seed", "2"]) == 0
    assert main(["simulate", "needle", "--out", str(d / "needle.csv"), "--scenario", "ideal", "--seed", "2"]) == 0
    truth = twin_truth()
    # the positioner the twin really has (Table 5), as a calibration file; no serial parts
    write_calibration(d / "positioner.json", dataclasses.replace(truth, probe=ProbeErrors(),
                                                                 needle=NeedleErrors(), meta={}))
    return d


def test_simulated_files_are_tagged(files):
    probe = (files / "probe.csv").read_text().splitlines()
    assert probe[0].startswith("# trusbot: kind=probe protocol=grid source=twin scenario=ideal seed=2")
    assert "marker_x_mm=25.0 marker_y_mm=0.0 marker_z_mm=40.0" in probe[0]
    assert len(probe) == 2 + 126
    needle = (files / "needle.csv").read_text().splitlines()
    assert needle[0].startswith("# trusbot: kind=needle") and len(needle) == 2 + 168


@pytest.mark.parametrize("method", ["lm", "map"])
def test_calibrate_probe_json_has_the_stage_outputs_and_names_what_it_cannot_see(files, capsys, method):
    assert main(["calibrate", "probe", str(files / "probe.csv"), "--method", method, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc["parameters"]) == set(ProbeErrors.NAMES)
    assert doc["average_error_mm"] < 0.05 < doc["initial_error_mm"]
    assert doc["seconds"] > 0 and "std" in doc and "observability" in doc
    truth = twin_truth().probe
    for n in ("daxis_x", "dc_x", "dtrans_y", "dscale"):
        assert abs(doc["parameters"][n] - getattr(truth, n)) < 4 * doc["std"][n]
    assert [h["parameter"] for h in doc["held"]] == ["dalpha", "ds"]
    assert [i["parameter"] for i in doc["identifiability"]["not_identifiable"]] == ["dalpha", "ds"]
    assert doc["inputs"]["marker_nominal_from"] == "the file's tags"
    assert doc["calibration"]["nominal"] is True
    if method == "map":
        assert doc["held"][0]["posterior_over_prior_sd"] == pytest.approx(1.0, abs=1e-4)
    else:
        assert "dalpha" not in doc["std"]


def test_calibrate_probe_text_says_which_calibration_units_and_the_held_offsets(files, capsys):
    assert main(["calibrate", "probe", str(files / "probe.csv"), "--marker-mm", "25", "0", "40"]) == 0
    out = capsys.readouterr()
    assert "calibration: nominal model" in out.out
    assert "probe, method map: average error" in out.out
    assert "dc_x" in out.out and " mm ± " in out.out and " rad ± " in out.out
    assert "dalpha" in out.out and "not identifiable: the prior; posterior sd / prior sd = 1.000000" in out.out
    assert "condition number" in out.out
    assert "warning: not identifiable from these measurements: dalpha" in out.err


def test_calibrate_needle_recovers_the_needle_errors(files, capsys):
    assert main(["calibrate", "needle", str(files / "needle.csv"), "--params", str(files / "positioner.json"),
                 "--method", "map", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    truth = twin_truth().needle
    for n in NeedleErrors.NAMES:
        assert abs(doc["parameters"][n] - getattr(truth, n)) < 4 * doc["std"][n] + 0.002, n
    assert doc["held"] == [] and doc["calibration"]["missing_needed"] == []
    assert doc["observability"]["condition_number"] < 30


def _old_format(files, tmp_path):
    """The simulated needle file without the measured guide line (a file written before it)."""
    from trusbot.io import read_needle_csv, write_needle_csv
    data = read_needle_csv(files / "needle.csv")
    path = tmp_path / "old.csv"
    write_needle_csv(path, dataclasses.replace(data, ins_mm=None, guide_mm=None))
    assert "guide_x_mm" not in path.read_text()
    return path


def test_calibrate_needle_needs_the_positioner_for_an_old_format_file(files, tmp_path, capsys):
    old = _old_format(files, tmp_path)
    assert main(["calibrate", "needle", str(old)]) == 2
    assert "needs --params CAL with the positioner's errors" in capsys.readouterr().err
    assert main(["calibrate", "needle", str(old), "--params", str(files / "positioner.json"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["reference"] == "positioner" and doc["inputs"]["reference"].startswith("positioner model from")
    truth = twin_truth().needle
    for n in NeedleErrors.NAMES:
        assert abs(doc["parameters"][n] - getattr(truth, n)) < 4 * doc["std"][n] + 0.002, n
    assert "pose_jackknife_std" in doc


def test_calibrate_needle_on_the_measured_guide_needs_no_params(files, capsys):
    header = (files / "needle.csv").read_text().splitlines()[1].split(",")
    assert header[9:15] == ["ins_x_mm", "ins_y_mm", "ins_z_mm", "guide_x_mm", "guide_y_mm", "guide_z_mm"]
    assert main(["calibrate", "needle", str(files / "needle.csv")]) == 0
    out = capsys.readouterr().out
    assert "calibration: nominal model" in out
    assert "reference of the fit: measured guide line (7 poses" in out
    assert main(["calibrate", "needle", str(files / "needle.csv"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["reference"] == "guide" and doc["guide_poses"] == 7 and "pose_jackknife_std" not in doc
    assert doc["calibration"]["missing_needed"] == []
    truth = twin_truth().needle
    for n in NeedleErrors.NAMES:
        assert abs(doc["parameters"][n] - getattr(truth, n)) < 4 * doc["std"][n], n


@pytest.mark.parametrize("column,value,message", [
    ("guide_y_mm", "nan", "nan is not a finite number"),
    ("ins_z_mm", "abc", "'abc' is not a number"),
    ("guide_z_mm", "+10", "guide point is 60"),  # 10 mm up: not 70 mm beyond T2
    ("guide_z_mm", "+200", "is not below T2"),
    ("ins_x_mm", "+80", "at most 50 mm is plausible"),
])
def test_bad_guide_values_exit_2_naming_line_and_column(files, tmp_path, capsys, column, value, message):
    rows = (files / "needle.csv").read_text().splitlines()
    header = rows[1].split(",")
    j = header.index(column)
    cells = rows[4].split(",")
    cells[j] = str(float(cells[j]) + float(value)) if value[0] == "+" else value
    rows[4] = ",".join(cells)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(rows) + "\n")
    assert main(["calibrate", "needle", str(bad), "--out", str(tmp_path / "cal.json")]) == 2
    err = capsys.readouterr().err
    assert f"line 5, column '{column}'" in err and message in err and "Traceback" not in err
    assert not (tmp_path / "cal.json").exists()


def test_a_needle_file_with_some_guide_columns_only_is_refused(files, tmp_path, capsys):
    rows = [r.split(",") for r in (files / "needle.csv").read_text().splitlines()[1:]]
    j = rows[0].index("guide_z_mm")
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(",".join(r[:j] + r[j + 1:]) for r in rows) + "\n")
    assert main(["calibrate", "needle", str(bad)]) == 2
    assert "line 1, column 'guide_z_mm'" in capsys.readouterr().err


def test_calibrate_out_keeps_the_other_parts_and_never_overwrites_an_input(files, tmp_path, capsys):
    src = files / "positioner.json"
    before = src.read_bytes()
    out1, out2 = tmp_path / "with-needle.json", tmp_path / "with-both.json"
    assert main(["calibrate", "needle", str(files / "needle.csv"), "--params", str(src), "--out", str(out1)]) == 0
    assert main(["calibrate", "probe", str(files / "probe.csv"), "--params", str(out1), "--method", "lm",
                 "--out", str(out2)]) == 0
    assert src.read_bytes() == before
    first, both, positioner = read_calibration(out1), read_calibration(out2), read_calibration(src)
    assert both.top == positioner.top and both.bottom == positioner.bottom
    assert both.assembly == positioner.assembly
    assert both.needle == first.needle != NeedleErrors()
    assert both.probe != ProbeErrors() and both.probe.dalpha == 0.0
    assert both.meta["method"] == {"needle": "map", "probe": "lm"}
    doc = json.loads(out2.read_text())
    assert set(doc) >= {"stages", "assembly", "probe", "needle"}
    assert "wrote" in capsys.readouterr().out
    # --out that is --params: refused before any work, the file unchanged
    assert main(["calibrate", "probe", str(files / "probe.csv"), "--params", str(out2), "--out", str(out2)]) == 2
    assert read_calibration(out2) == both


@pytest.mark.parametrize("command,line,column,edit", [
    ("probe", 5, "marker_y_mm", lambda rows: rows[4].replace(rows[4].split(",")[3], "abc", 1)),
    ("needle", 3, "tip_x_mm", None),  # rows[2]: the tag is line 1, the header line 2
])
def test_bad_files_exit_2_naming_line_and_column(files, tmp_path, capsys, command, line, column, edit):
    rows = (files / f"{command}.csv").read_text().splitlines()
    if edit is not None:
        rows[4] = edit(rows)
    else:  # a needle tip 80 mm from where the design puts it
        cells = rows[2].split(",")
        cells[6] = str(float(cells[6]) + 80.0)
        rows[2] = ",".join(cells)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(rows) + "\n")
    argv = ["calibrate", command, str(bad), "--out", str(tmp_path / "cal.json")]
    if command == "needle":
        argv += ["--params", str(files / "positioner.json")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"line {line}, column '{column}'" in err and "Traceback" not in err
    assert not (tmp_path / "cal.json").exists()


def test_a_file_of_the_other_kind_is_refused(files, capsys):
    assert main(["calibrate", "probe", str(files / "needle.csv")]) == 2
    assert "missing column 'probe_rotation_rad'" in capsys.readouterr().err
    assert main(["calibrate", "stage", str(files / "probe.csv"), "--stage", "top"]) == 2
    assert "missing column 'theta1_rad'" in capsys.readouterr().err


def test_simulate_probe_with_truth_file_uses_its_probe_errors(tmp_path):
    """--truth makes the twin's true errors those of a file: with a zero probe part the data fit
    the nominal model except for the marker's mounting error."""
    truth = tmp_path / "truth.json"
    write_calibration(truth, Calibration.paper_table5())  # no probe part: zero errors
    out = tmp_path / "p.csv"
    assert main(["simulate", "probe", "--truth", str(truth), "--out", str(out), "--scenario", "ideal"]) == 0
    from trusbot.calibration.serial import calibrate_probe
    from trusbot.io import read_probe_csv
    r = calibrate_probe(read_probe_csv(out), "lm")
    for n in ("daxis_x", "dc_x", "dscale"):
        assert abs(getattr(r.parameters, n)) < 4 * r.std[n]


def test_calibrate_needle_judges_the_tips_against_its_params(tmp_path, capsys):
    """A robot far from the design (stage planes 49 mm low, disc centres 15 mm off: a plausible
    calibration), simulated by the twin: its tips are 50 mm and more from the design's, and
    ``calibrate needle --params`` used to refuse them (exit 2); against --params they are its own."""
    from trusbot.params import AssemblyErrors, StageErrors
    far = Calibration(top=StageErrors(dx=15.0), bottom=StageErrors(dx=15.0),
                      assembly=AssemblyErrors(dz_t=-49.0, dz_b=-49.0))
    write_calibration(tmp_path / "far.json", far)
    assert main(["simulate", "needle", "--truth", str(tmp_path / "far.json"), "--params", str(tmp_path / "far.json"),
                 "--scenario", "ideal", "--out", str(tmp_path / "n.csv")]) == 0
    capsys.readouterr()
    assert main(["calibrate", "needle", str(tmp_path / "n.csv"), "--params", str(tmp_path / "far.json"),
                 "--method", "map", "--out", str(tmp_path / "cal.json")]) == 0, capsys.readouterr().err
