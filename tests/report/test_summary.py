from trusbot import paper
from trusbot.report.summary import demo_summary


def _results():
    row = {"initial_error_mm": 2.0, "average_error_mm": 1.0, "physical": True}
    return {"tables_2_3": {s: {"ours": {"infopso": row, "pso": {**row, "physical": False}}}
                           for s in ("top", "bottom")},
            "verification": {"ours": {"infopso": {"z_mm": [-140.0, -200.0], "original_error_mm": [1.5, 2.5],
                                                  "modified_error_mm": [0.5, 1.25]}}},
            "insertion": {"runs": {"calibrated": {"tip_error_mm": 0.25}}}}


def test_summary_shows_ours_beside_the_papers_numbers(monkeypatch):
    text = demo_summary(_results())
    assert "2.778 -> 1.499" in text and "1.543 -> 0.975" in text  # Tables 2-3
    assert "1.497 -> 0.963" in text and "2.654 -> 1.846" in text  # Fig. 18
    assert "2.000 -> 1.000" in text and "1.500 -> 0.500" in text and "0.250 mm" in text
    assert "pso:UNPHYSICAL" in text
    monkeypatch.setitem(paper.FIG18, "modified_error_mm", [0.111, 0.222])
    assert "1.497 -> 0.111" in demo_summary(_results())  # read from paper.py, not typed in
