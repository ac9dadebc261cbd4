"""The whole chain on the twin (twin/chain.py): registration, predicted against actual tip error, radius map."""

import numpy as np

from trusbot.calibration import calibrate_assembly, calibrate_stage
from trusbot.calibration.two_step import calibration_from_results
from trusbot.params import RobotGeometry
from trusbot.twin.chain import run_chain


def _map_calibration(data):
    rt, rb = calibrate_stage(data.top, "map"), calibrate_stage(data.bottom, "map")
    ra = calibrate_assembly(data.assembly, calibration_from_results(rt, rb), "map")
    return calibration_from_results(rt, rb, ra)


def test_chain_numbers_are_computed_and_change_with_the_inputs(paper):
    cal = _map_calibration(paper)
    a = run_chain(paper.robot, cal, RobotGeometry(), rng=1, n_targets=8, grid_points=7)
    b = run_chain(paper.robot, cal, RobotGeometry(), rng=2, n_targets=8, grid_points=7)
    for doc in (a, b):
        reg = doc["registration"]
        assert reg["outlier_lines"] == [] and 0 < reg["fre_mm"] < 5
        assert reg["translation_error_found_mm"] < 3 * reg["predicted_tre_at_centroid_mm"] + 1.0
        assert len(doc["targets"]) == 8
        # a positioner-only calibration: the needle driver's tolerances stand in, and it says so;
        # the stage fits' replicates (the paper protocol repeats each pose) show their residual is
        # the paper scenario's pose scatter, not a misfit (lack of fit not significant): no
        # model-error assumption for them (before the replicates reached the budget, the chi-square
        # test of σ̂ against the tracker's σ named that scatter a misfit)
        assert [a.split(":")[0] for a in doc["assumptions"]] == ["needle"]
        for t in doc["targets"]:
            assert t["predicted_95_mm"] > 0 and t["actual_error_mm"] >= 0
        r = np.array(doc["radius_map"]["radius_95_mm"], float)
        assert r.shape == (7, 7) and np.isfinite(r[3, 3]) and np.isnan(r[0, 0])  # corner outside the circle
    assert a["registration"]["fre_mm"] != b["registration"]["fre_mm"]
    assert a["targets"][0]["true_target_mm"] != b["targets"][0]["true_target_mm"]
