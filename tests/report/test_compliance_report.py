"""The report's load section, from a results dict (numbers placed where they belong)."""

from trusbot.report.compliance_html import compliance_section


def _stage(model, before, after, p, direction=None):
    return {"model": model, "initial_error_mm": before, "average_error_mm": after, "reason": "",
            "lack_of_fit": {"pure_error_mm": [0.1, 0.1], "lack_of_fit_p": p, "summary": f"summary {model} {p}"},
            "compliance": None if direction is None else {"load_direction_deg": direction}}


def _scenario(after_k, after_c, ratio):
    cv = {"held_out_rms_mm": {"kinematic": after_k, "compliance": after_c}, "spread_mm": {"kinematic": 0.05,
          "compliance": 0.01}, "improvement_mm": after_k - after_c, "threshold_mm": 0.07, "chosen": "compliance"}
    stages = {m: {s: _stage("compliance" if m != "kinematic" else "kinematic", 3.0, after_c if m != "kinematic"
                            else after_k, 1e-9, -70.0 if m != "kinematic" else None) for s in ("top", "bottom")}
              for m in ("kinematic", "compliance", "auto")}
    for s in ("top", "bottom"):
        stages["auto"][s]["cross_validation"] = cv
    return {"stages": stages, "assembly": {m: {"model": m} for m in ("kinematic", "compliance", "auto")},
            "verification": {m: {"modified_error_mm": [0.5, 0.8 if m == "kinematic" else 0.2]}
                             for m in ("kinematic", "compliance", "auto")},
            "by_radius": {s: {"bins_mm": [[0, 10], [10, 20]], "mean_error_mm": [ratio, 1.0]}
                          for s in ("top", "bottom")}}


def test_section_shows_the_numbers_and_the_paper_beside_them():
    text = compliance_section({"compliance": {"paper": _scenario(1.4, 1.41, 1.0),
                                              "paper-load": _scenario(1.35, 0.18, 2.6)}}, "<figure>F</figure>")
    assert "0.963" in text and "1.846" in text  # the paper's verification beside ours
    assert "1.350 ± 0.050" in text and "0.180 ± 0.010" in text
    assert "2.6× its outermost bin's on paper-load" in text and "1.0× its outermost bin's on paper" in text
    assert "summary kinematic 1e-09" in text and "<figure>F</figure>" in text
    assert "-70°" in text


def test_no_study_no_section():
    assert compliance_section({}) == ""
