import json
import re
from pathlib import Path

import pytest

from trusbot.cli import main
from trusbot.io import read_calibration
from trusbot.errors import OutputFileError
from trusbot.report.demo import check_demo_folder, run_demo


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    results = run_demo(out, seed=3, quick=True)
    return out, results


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


def test_report_references_only_files_that_exist(demo):
    out, _ = demo
    text = (out / "report.html").read_text()
    refs = re.findall(r"(?:href|src)='([^']+)'", text)
    assert refs
    for ref in refs:
        if ref.startswith("data:"):
            continue
        assert (out / ref).is_file(), ref
    assert text.count("data:image/png;base64,") == 6
    assert text.count("data:image/gif;base64,") == 1


def test_report_shows_paper_disagreements(demo):
    text = (demo[0] / "report.html").read_text()
    assert "43.8 %" in text and "30.4 %" in text
    assert "not</b> meet the 50° cone" in text


def test_demo_calibration_file_is_usable_with_params(demo, capsys):
    out, _ = demo
    cal = read_calibration(out / "calibration.json")
    assert cal.assembly.dz_b == pytest.approx(-4.85, abs=0.5)
    assert main(["plan", "--target", "0", "5", "-180", "--params", str(out / "calibration.json")]) == 0


def _numbers(r):
    r = dict(r)
    r.pop("timing_s")
    for stage in ("top", "bottom"):
        for row in r["tables_2_3"][stage]["ours"].values():
            row.pop("seconds")
    for row in r["table4"]["ours"].values():
        row.pop("seconds")
    for run in r["insertion"]["runs"].values():
        run.pop("move_seconds", None)
    return r


def test_same_seed_same_numbers(demo, tmp_path):
    _, first = demo
    again = run_demo(tmp_path, seed=3, quick=True)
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
        run_demo(out, seed=3, quick=True)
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
    def interrupt(name):
        if name == "workspace":
            raise KeyboardInterrupt
    new = tmp_path / "new"
    with pytest.raises(KeyboardInterrupt):
        run_demo(new, quick=True, step=interrupt)
    assert not new.exists()
    old = tmp_path / "old"
    old.mkdir()
    (old / "report.html").write_text("the old report")
    (old / "notes.txt").write_text("mine")
    with pytest.raises(KeyboardInterrupt):
        run_demo(old, quick=True, step=interrupt, force=True)
    assert sorted(p.name for p in old.iterdir()) == ["notes.txt", "report.html"]
    assert (old / "report.html").read_text() == "the old report"


def test_report_shows_the_insertion_in_3d_and_animated(demo):
    out, results = demo
    page = (out / "report.html").read_text()
    assert "data:image/gif;base64," in page and "insertion_3d.png" in page
    from PIL import Image
    with Image.open(out / "insertion.gif") as im:
        # the hold frames at the end merge into the last one
        assert im.n_frames == results["insertion"]["animation_frames"] - 4
    assert results["timing_s"]["insertion figures"] > 0
