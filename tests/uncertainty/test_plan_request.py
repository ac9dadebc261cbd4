"""A plan asked for as a user gives its target (uncertainty/plan_request.py), and what ``trusbot plan`` prints."""

import json
import math

import numpy as np
import pytest

from trusbot.cli import main
from trusbot.errors import ConfigError
from trusbot.params import Calibration, RobotGeometry
from trusbot.twin.robot import DriveConfig
from trusbot.uncertainty import ImageTarget, plan_with_budget
from trusbot.uncertainty.plan_request import calibration_parts, plan_document, plan_request

ASK = dict(geometry=RobotGeometry(), calibration=Calibration.paper_table5(),
           joint_resolution=DriveConfig().resolution())


def test_an_image_plane_target_is_the_budgeted_plan_of_its_image_target():
    got = plan_request(sagittal_mm=np.array([45.0, 52.0]), probe_rotation_rad=0.1, probe_translation_mm=40.0, **ASK)
    want = plan_with_budget(image_target=ImageTarget("sagittal", np.array([45.0, 52.0]), 0.1, 40.0), **ASK)
    np.testing.assert_array_equal(got.plan.joints, want.plan.joints)
    assert got.budget.radius_mm == want.budget.radius_mm
    got = plan_request(transverse_mm=np.array([5.0, 40.0]), probe_translation_mm=30.0, **ASK)
    want = plan_with_budget(image_target=ImageTarget("transverse", np.array([5.0, 40.0]), 0.0, 30.0), **ASK)
    np.testing.assert_array_equal(got.plan.joints, want.plan.joints)


@pytest.mark.parametrize("targets,match", [
    ({}, "exactly one target"),
    ({"target_mm": [3.0, 4.0, -200.0], "sagittal_mm": [45.0, 52.0]}, "exactly one target"),
    ({"image_mm": [0.0, 0.0, 40.0]}, "needs the image's registration"),
])
def test_anything_but_one_target_is_refused(targets, match):
    with pytest.raises(ConfigError, match=match):
        plan_request(**targets, **ASK)


def test_the_probe_is_a_part_used_only_for_an_image_plane_target():
    assert "probe" in calibration_parts(in_image_plane=True)
    assert "probe" not in calibration_parts(in_image_plane=False)


def test_plan_json_is_the_document_of_the_library_call(capsys, tmp_path):
    from trusbot.io import write_calibration
    cal = tmp_path / "cal.json"
    write_calibration(cal, Calibration.paper_table5())
    assert main(["plan", "--sagittal", "45", "52", "--probe-rotation-deg", "5", "--probe-translation-mm", "40",
                 "--params", str(cal), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    planned = plan_request(sagittal_mm=np.array([45.0, 52.0]), probe_rotation_rad=math.radians(5),
                           probe_translation_mm=40.0, **ASK)
    doc = json.loads(json.dumps(plan_document(planned, calibration=printed["calibration"])))
    assert printed == doc
    assert list(printed)[:len(planned.plan.to_dict())] == list(planned.plan.to_dict())
