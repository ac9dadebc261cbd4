import dataclasses
import json
import re
from pathlib import Path
import numpy as np

import pytest

from trusbot.cli import main
from trusbot.io import read_calibration
from trusbot.io.json_values import json_default
from trusbot.errors import OutputFileError
from trusbot.report.demo import DEMO_STEPS, check_demo_folder, run_demo, write_demo
from trusbot.report.experiment import DemoResult, compute_demo


@pytest.fixture(scope="module")
def demo(quick_demo):
    """The quick demo of tests/report/conftest.py (seed 3): its folder and results."""
    return quick_demo.out, quick_demo.results


def test_demo_progress_is_done_and_total_once_per_step(quick_demo):
    n = len(DEMO_STEPS)
    assert quick_demo.progress == [(k, n) for k in range(n + 1)]


def test_demo_writes_every_output(demo):
    out, results = demo
    for name in ("report.html", "results.json", "calibration.json", "calibration_map.json"):
        assert (out / name).stat().st_size > 0
    for group in results["files"].values():
        for f in group:
            assert (out / f).is_file(), f


def test_results_json_holds_every_table(demo):
    out, _ = demo
    r = json.loads((out / "results.json").read_text())
    assert {"homing", "workspace", "table1", "tables_2_3", "table4", "table5", "verification",
            "insertion"} <= set(r)
    for stage in ("top", "bottom"):
        assert set(r["tables_2_3"][stage]["ours"]) == {"infopso", "pso", "lm", "map"}
        assert "paper" in r["tables_2_3"][stage]
    assert r["table1"]["groups"] == [["dtheta1", "dtheta2"], ["dd1", "dr"], ["dd2", "dx", "dy"]]
    assert len(r["verification"]["ours"]["infopso"]["z_mm"]) == 2
    assert r["insertion"]["interlock"]["refused"] is True


def results_figures(out):
    return json.loads((out / "results.json").read_text())["files"]["figures"]


def test_report_references_only_files_that_exist(demo):
    out, _ = demo
    text = (out / "report.html").read_text()
    refs = re.findall(r"(?:href|src)='([^']+)'", text)
    assert refs
    for ref in refs:
        if ref.startswith("data:"):
            continue
        assert (out / ref).is_file(), ref
    figures = results_figures(out)
    assert text.count("data:image/png;base64,") == sum(f.endswith(".png") for f in figures)
    # the insertion and the closed-loop insertion in tissue
    assert text.count("data:image/gif;base64,") == sum(f.endswith(".gif") for f in figures) == 2


def test_report_shows_paper_disagreements(demo):
    text = (demo[0] / "report.html").read_text()
    assert "43.8 %" in text and "30.4 %" in text
    assert "not</b> meet the 50° cone" in text


def test_demo_calibration_file_is_usable_with_params(demo, capsys):
    out, _ = demo
    cal = read_calibration(out / "calibration.json")
    assert cal.assembly.dz_b == pytest.approx(-4.85, abs=0.5)
    assert main(["plan", "--target", "0", "5", "-180", "--params", str(out / "calibration.json")]) == 0
    # its provenance names the report's own data files by their hashes (computed here)
    import hashlib
    prov = json.loads((out / "calibration.json").read_text())["provenance"]
    assert [d["path"] for d in prov["data"]] == [f"data/{n}.csv" for n in
                                                 ("top_stage", "bottom_stage", "assembly", "probe", "needle")]
    for d in prov["data"]:
        assert d["sha256"] == hashlib.sha256((out / d["path"]).read_bytes()).hexdigest()
        assert d["tag"].startswith("# trusbot: kind=")


def _numbers(r):
    r = dict(r)
    r.pop("timing_s")
    for stage in ("top", "bottom"):
        for row in r["tables_2_3"][stage]["ours"].values():
            row.pop("seconds")
        for row in r["tables_2_3"][stage]["variants"].values():
            if isinstance(row, dict):
                row.pop("seconds")
    for row in r["table4"]["ours"].values():
        row.pop("seconds")
    for run in r["insertion"]["runs"].values():
        run.pop("move_seconds", None)
    return r


def test_same_seed_same_numbers_computed_apart_from_the_files(demo, tmp_path, monkeypatch):
    # compute_demo writes nothing (here: not in the working folder) and gives a frozen DemoResult;
    # write_demo's results.json is its to_dict with the animation's frames, timings and files
    _, first = demo
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    result = compute_demo(rng=3, quick=True)
    assert list(work.iterdir()) == []
    assert isinstance(result, DemoResult)
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.meta = {}  # type: ignore[misc]
    out = tmp_path / "out"
    out.mkdir()
    again = write_demo(result, out)
    assert json.dumps(again, indent=2, default=json_default) + "\n" == (out / "results.json").read_text()
    computed = json.loads(json.dumps(result.to_dict()))
    assert set(again) == set(computed) | {"files"}
    assert {k: v for k, v in again["insertion"].items() if k != "animation_frames"} == computed["insertion"]
    assert _numbers(json.loads(json.dumps(again))) == _numbers(json.loads(json.dumps(first)))


def test_demo_cli_prints_summary_and_report_path(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "d"), "--quick", "--scenario", "ideal"]) == 0
    out = capsys.readouterr().out
    assert "report:" in out and str(Path(tmp_path / "d" / "report.html")) in out
    assert "verification z = -200 mm" in out


def test_demo_refuses_an_existing_report_without_force(demo, tmp_path, capsys):
    out, _ = demo
    before = (out / "report.html").read_bytes()
    with pytest.raises(OutputFileError, match=r"holds a report already \(report.html, "
                       r"results.json, calibration.json, ...\); give --force"):
        run_demo(out, rng=3, quick=True)
    assert main(["demo", "--out", str(out), "--quick"]) == 2
    assert "give --force to replace it" in capsys.readouterr().err
    assert (out / "report.html").read_bytes() == before
    check_demo_folder(out, force=True)


def test_demo_out_naming_a_file_is_refused(tmp_path, capsys):
    f = tmp_path / "top.csv"
    f.write_text("theta1_rad\n")
    assert main(["demo", "--out", str(f), "--quick"]) == 2
    assert "--out names a file; demo writes a folder" in capsys.readouterr().err
    assert f.read_text() == "theta1_rad\n" and sorted(tmp_path.iterdir()) == [f]


def test_interrupted_demo_creates_nothing_and_keeps_an_old_report(tmp_path):
    def interrupt(done, total):
        if DEMO_STEPS[done] == "workspace":
            raise KeyboardInterrupt
    new = tmp_path / "new"
    with pytest.raises(KeyboardInterrupt):
        run_demo(new, quick=True, progress=interrupt)
    assert not new.exists()
    old = tmp_path / "old"
    old.mkdir()
    (old / "report.html").write_text("the old report")
    (old / "notes.txt").write_text("mine")
    with pytest.raises(KeyboardInterrupt):
        run_demo(old, quick=True, progress=interrupt, force=True)
    assert sorted(p.name for p in old.iterdir()) == ["notes.txt", "report.html"]
    assert (old / "report.html").read_text() == "the old report"


@pytest.fixture(scope="module")
def other_demo(tmp_path_factory):
    """The demo on another geometry (smaller Δ range, lower top stage) and the ideal scenario."""
    from trusbot.io.geometry_file import geometry_from_mapping
    geometry = geometry_from_mapping({"top": {"delta_min_deg": 32.0}, "assembly": {"z_t_mm": -30.0}})
    out = tmp_path_factory.mktemp("other")
    return out, run_demo(out, rng=4, quick=True, scenario="ideal", geometry=geometry), geometry


def _text(out):
    return re.sub(r"<[^>]+>", " ", (out / "report.html").read_text())


def test_report_workspace_numbers_follow_the_geometry(demo, other_demo):
    import math
    from trusbot.kinematics.stage_fk import stage_reach_mm
    out, results, geometry = other_demo
    text = _text(out)
    cone = next(q for q in results["workspace"]["requirements"] if q["name"] == "insertion_cone")
    reach = stage_reach_mm(geometry.top)[0]
    height = geometry.z_t_mm - geometry.insertion_plane_z_mm
    assert cone["achieved_apex_deg_at_center"] == pytest.approx(2 * math.degrees(math.atan(reach / height)))
    assert f"atan({reach:.3f}/{height:.0f})" in text
    assert f"apex {cone['achieved_apex_deg_at_center']:.2f}°" in text
    assert "33.76" not in text and "34.896" not in text
    assert "33.76" in _text(demo[0])


def test_report_truth_row_uses_the_geometry_stage_heights(other_demo):
    out, results, geometry = other_demo
    truth_z_t = geometry.z_t_mm + results["table4"]["truth"]["dz_t"]
    assert re.search(r"twin's truth\s+" + re.escape(f"{truth_z_t:.3f}"), _text(out))


def test_report_pso_note_is_judged_per_scenario(demo, other_demo):
    """Paper scenario: LM's optimum is unphysical. Ideal scenario: it is physical, and the note says so."""
    paper_text, ideal_text = _text(demo[0]), _text(other_demo[0])
    paper_lm = demo[1]["tables_2_3"]["top"]["ours"]["lm"]
    ideal_lm = other_demo[1]["tables_2_3"]["top"]["ours"]["lm"]
    assert not paper_lm["physical"] and ideal_lm["physical"]
    assert "push an unconstrained fit that finishes into unphysical lengths" in paper_text
    assert "The least-squares optimum of these data (LM, converged) is physical" in ideal_text
    assert "push an unconstrained fit" not in ideal_text.split("bottom stage.")[0]


def test_report_compares_infopso_rules_and_equal_budget(demo):
    for stage in ("top", "bottom"):
        var = demo[1]["tables_2_3"][stage]["variants"]
        info = demo[1]["tables_2_3"][stage]["ours"]["infopso"]
        assert var["pso_equal_budget"]["nfev"] <= var["infopso_nfev"]
        assert var["infopso_nfev"] == info["nfev"]
        assert "paper's own stopping rule" in _text(demo[0])


def test_report_flags_weakly_identified_offsets(demo):
    weak = demo[1]["table4"]["ours"]["map"]["weakly_identified"]
    std = demo[1]["table4"]["ours"]["map"]["std"]
    assert {w["name"] for w in weak} == {n for n, s in std.items() if s > 0.5}
    for w in weak:
        assert f"{w['name']} is weakly identified" in _text(demo[0])


def test_boxplot_caption_is_computed_from_the_groups(demo):
    text = _text(demo[0])
    for z, groups in zip(demo[1]["verification"]["ours"]["infopso"]["z_mm"], demo[1]["verification"]["groups"]):
        n_lower = sum(g["lower"] for g in groups)
        assert f"At z = {z:.0f} mm the modified model's median is lower in {n_lower} of {len(groups)}" in text
    assert "lower and tighter." not in text


def test_summary_has_the_assembly_row(demo):
    assert "two-stage (assembly) average error" in _text(demo[0])


def test_report_shows_the_insertion_in_3d_and_animated(demo):
    out, results = demo
    page = (out / "report.html").read_text()
    assert "data:image/gif;base64," in page and "insertion_3d.png" in page
    from PIL import Image
    with Image.open(out / "insertion.gif") as im:
        # the hold frames at the end merge into the last one: the count is the file's
        assert im.n_frames == results["insertion"]["animation_frames"]
    assert results["timing_s"]["insertion figures"] > 0


def test_demo_calibrates_the_serial_parts_and_reports_them(demo, other_demo):
    out, r = demo
    s = r["serial"]
    probe, needle = s["probe"], s["needle"]
    # the probe's zero offsets cannot be seen by a marker: said as such, their prior kept
    assert [n for n, ok in probe["identifiable"].items() if not ok] == ["dalpha", "ds"]
    assert all(needle["identifiable"].values())
    for x in (probe, needle):
        assert x["average_error_mm"] < 0.95 * x["initial_error_mm"]
    # the probe (tracker noise only) is found within a few sd of the truth
    for n, ok in probe["identifiable"].items():
        if ok:
            assert abs(probe["parameters"][n] - probe["truth"][n]) < 5 * probe["std"][n], n
    # the needle in the paper scenario: what lies beyond 3 sd of the truth is flagged in the report
    z = {n: (needle["parameters"][n] - needle["truth"][n]) / needle["std"][n] for n in needle["parameters"]}
    flagged = [n for n, v in z.items() if abs(v) > 3]
    warn = re.findall(r"<p class='warn'>([^<]*found more than 3 posterior sd[^<]*)</p>",
                      (out / "report.html").read_text())
    assert bool(flagged) == bool(warn)
    if flagged:
        assert warn[0].startswith(", ".join(flagged) + ":")
    # without the positioner's pose scatter (ideal scenario) the needle is found within its sd
    ideal = other_demo[1]["serial"]["needle"]
    for n in ideal["parameters"]:
        assert abs(ideal["parameters"][n] - ideal["truth"][n]) < 5 * ideal["std"][n], n
    assert probe["std"]["dalpha"] == pytest.approx(probe["prior_sd"]["dalpha"], rel=1e-3)
    # the needle is referred to the guide line measured at each pose, said so; no positioner-model extras
    assert needle["reference"] == "guide" and "with_true_positioner" not in needle
    text = _text(out)
    assert "referred to the guide line measured at each pose" in text
    assert "The serial parts" in text and "not identifiable" in text
    assert f"{probe['parameters']['daxis_x']:.5f}" in text and f"{needle['std']['ds0']:.4f}" in text
    # the calibration files carry the serial parts and their covariances: plan needs no warning
    cal = read_calibration(out / "calibration_map.json")
    assert cal.needle.as_array().any() and cal.probe.as_array().any()
    assert {"needle", "probe"} <= set(cal.meta["covariance"])
    # the other run (another seed, geometry and scenario) reports other numbers
    other = other_demo[1]["serial"]
    assert other["needle"]["parameters"] != needle["parameters"]
    assert f"{other['needle']['parameters']['ds0']:.4f}" in _text(other_demo[0])


def test_demo_image_target_follows_the_true_probe(demo):
    _, r = demo
    ins = r["insertion"]
    # the lesion is where the TRUE probe puts the image point, not the design probe
    design, true = np.array(ins["design_probe_target_mm"]), np.array(ins["target_mm"])
    assert np.linalg.norm(true - design) > 0.3
    cal = ins["runs"]["calibrated"]
    # the calibrated plan maps the image with its calibrated probe (whose zero offsets dalpha, ds
    # a marker cannot see stay at their prior mean, so it does not land on the lesion either)
    assert np.linalg.norm(np.array(cal["planned_target_mm"]) - design) > 0.1
    assert cal["tip_error_mm"] < ins["runs"]["nominal"]["tip_error_mm"]


def test_demo_chain_budgets_plane_targets_with_the_serial_calibrations(demo):
    out, r = demo
    c = r["chain"]
    # every part calibrated, with covariance; the stage fits' replicates show their residual is the
    # paper scenario's pose scatter (lack of fit not significant), so it enters as pose scatter and
    # no misfit is assumed (before the replicates reached the budget, a chi-square test of σ̂
    # against the tracker's σ named it a misfit of top and bottom)
    assert c["assumptions"] == []
    assert c["sources"]["sagittal_image"]["probe"] == "covariance"
    # the needle is calibrated on the measured guide line, where its model covariance is honest:
    # no leave-one-pose-out sd (calibrate_needle reports it on the positioner model only) widens it
    assert c["sources"]["registered_image"]["needle"] == "covariance"
    cal = read_calibration(out / "calibration_map.json")
    assert "needle" not in (cal.meta.get("pose_jackknife_std") or {})
    assert len(c["plane_targets"]) > 0
    assert all("probe_manipulator" in t["contributions_95_mm"] for t in c["plane_targets"])
    assert all("probe_manipulator" not in t["contributions_95_mm"] for t in c["targets"])
    inside = sum(t["inside_95"] for t in c["plane_targets"])
    assert f"{inside} of {len(c['plane_targets'])}" in _text(out)


def test_in_tissue_section_open_and_closed_loop_with_frames_and_gif(demo):
    from PIL import Image
    out, results = demo
    t = results["tissue"]
    assert len(t["targets"]) == 1 and t["targets"][0]["moves"] > 0
    # a failed detection is said in the JSON and the report, never dropped in silence
    x = t["targets"][0]
    assert len(x["misses"]) == x["sagittal_missed"] + x["transverse_missed"] + x["rejected"]
    for name in ("tissue_errors.png", "tissue_frames.png", "tissue_insertion.gif"):
        assert (out / name).stat().st_size > 0
    with Image.open(out / "tissue_insertion.gif") as gif:
        assert gif.n_frames == t["targets"][0]["steps"] > 1
    report = (out / "report.html").read_text()
    assert "In tissue" in report and "closed-loop error" in report
