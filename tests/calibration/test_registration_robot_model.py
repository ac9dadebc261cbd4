"""Registration with the robot's modelled error at each needle-tip fiducial."""

import json
import math

import numpy as np
import pytest
from scipy import stats

from trusbot.calibration.registration import register, tre_covariance
from trusbot.calibration.registration_file import read_registration, write_registration
from trusbot.errors import DataFileError, RegistrationError
from trusbot.io.fiducials import FiducialData
from trusbot.params import JOINT_NAMES, Calibration
from trusbot.planning import plan
from trusbot.uncertainty import (ErrorSources, robot_tip_covariance, sources_from_calibration,
                                 tip_error_budget)


def _fiducials(rng, n=12):
    return rng.uniform(-20, 20, (n, 3)) + [0, 0, -195.0]


def test_image_part_is_what_the_robot_model_leaves():
    rng = np.random.default_rng(0)
    F = _fiducials(rng, 40)
    robot = np.broadcast_to(np.diag([1.0, 1.0, 0.0]), (40, 3, 3))  # in-plane scatter only
    base = F + rng.normal(size=F.shape) * [1.0, 1.0, 0.0]
    image = F + rng.normal(0, 0.3, F.shape)
    reg = register(image, base, base_covariance_mm2=robot)
    assert reg.image_sigma_mm == pytest.approx(0.3, abs=0.12)
    assert np.allclose(reg.fle_covariance_mm2[0], robot[0] + reg.image_sigma_mm**2 * np.eye(3))
    # the TRE keeps that shape: z is determined by the image alone
    C = reg.tre_covariance(np.array([0.0, 0, -195]))
    assert C[2, 2] < 0.3 * C[0, 0]
    assert np.allclose(C, tre_covariance(np.array([0.0, 0, -195]), base,
                                         fle_covariance_mm2=reg.fle_covariance_mm2))
    with pytest.raises(RegistrationError, match="shape"):
        register(image, base, base_covariance_mm2=np.eye(3))


def test_file_round_trip_keeps_the_robot_model(tmp_path):
    rng = np.random.default_rng(1)
    F = _fiducials(rng)
    cov = np.broadcast_to(0.5 * np.eye(3), (12, 3, 3))
    reg = register(F + rng.normal(0, 0.3, F.shape), F + rng.normal(0, 0.7, F.shape), base_covariance_mm2=cov)
    write_registration(tmp_path / "r.json", reg)
    back = read_registration(tmp_path / "r.json")
    assert np.allclose(back.fle_covariance_mm2, reg.fle_covariance_mm2)
    assert back.image_sigma_mm == pytest.approx(reg.image_sigma_mm)
    doc = json.loads((tmp_path / "r.json").read_text())
    doc["base_covariance_mm2"] = [[1.0]]
    (tmp_path / "r.json").write_text(json.dumps(doc))
    with pytest.raises(DataFileError, match="base_covariance_mm2"):
        read_registration(tmp_path / "r.json")


def test_registration_keeps_its_fiducial_joints_through_the_file(tmp_path):
    rng = np.random.default_rng(2)
    F = _fiducials(rng)
    q = rng.uniform(-0.1, 0.1, (12, 8))
    reg = register(F + rng.normal(0, 0.3, F.shape), F, fiducial_joints=q)
    write_registration(tmp_path / "r.json", reg)
    back = read_registration(tmp_path / "r.json")
    assert np.array_equal(back.fiducial_joints, q)
    # the budget takes them as the registration's own (the joint model of needle-tip fiducials)
    assert np.array_equal(sources_from_calibration(Calibration(), registration=back).fiducial_joints, q)
    assert read_registration(tmp_path / "r.json").fiducial_joints is not None
    without = register(F + rng.normal(0, 0.3, F.shape), F)
    assert without.fiducial_joints is None and without.to_dict()["fiducial_joints"] is None
    with pytest.raises(RegistrationError, match=r"shape \(12, 8\)"):
        register(F, F, fiducial_joints=q[:3])
    doc = json.loads((tmp_path / "r.json").read_text())
    doc["fiducial_joints"] = q[:, :7].tolist()
    (tmp_path / "r.json").write_text(json.dumps(doc))
    with pytest.raises(DataFileError, match="fiducial_joints"):
        read_registration(tmp_path / "r.json")


def test_fiducial_joints_are_read_and_checked():
    d = FiducialData(np.zeros((2, 3)), np.zeros((2, 3)), np.array([2, 3]),
                     {n: ["0.1", "0.2"] for n in JOINT_NAMES})
    assert d.joints().shape == (2, 8)
    assert FiducialData(np.zeros((2, 3)), np.zeros((2, 3)), np.array([2, 3])).joints() is None
    d.extra["needle_insertion_mm"][1] = "deep"
    with pytest.raises(DataFileError, match="line 3, column 'needle_insertion_mm'"):
        d.joints("f.csv")


def test_robot_tip_covariance_is_the_budget_without_registration():
    cal = Calibration.paper_table5()
    q = plan([4.0, -3.0, -200.0], calibration=cal).joints
    s = sources_from_calibration(cal, pose_sigma_mm={"top": 0.5, "bottom": 0.4})
    C = robot_tip_covariance(np.stack([q, q]), s, calibration=cal)
    assert C.shape == (2, 3, 3)
    assert np.allclose(C[0], tip_error_budget(q, s, calibration=cal).covariance_mm2)


def test_an_estimated_fle_widens_the_registration_term_to_the_f_quantile():
    rng = np.random.default_rng(2)
    F = _fiducials(rng, 6)
    t = np.array([4.0, -3.0, -200.0])
    reg = register(F + rng.normal(0, 0.3, F.shape), F)
    cal = Calibration.paper_table5()
    q = plan(t, calibration=cal).joints
    zero = ErrorSources({k: np.zeros((n, n)) for k, n in (("top", 7), ("bottom", 7), ("assembly", 6))},
                        {"top": 0.0, "bottom": 0.0}, registration=reg)
    b = tip_error_budget(q, zero, calibration=cal, target_mm=t)
    widen = 3 * stats.f.ppf(0.95, 3, 12) / stats.chi2.ppf(0.95, 3)
    assert np.allclose(b.contributions["registration"], widen * reg.tre_covariance(t))
    given = register(F + rng.normal(0, 0.3, F.shape), F, fle_mm=math.sqrt(3) * 0.3)
    b = tip_error_budget(q, ErrorSources(zero.parameter_covariance, zero.pose_sigma_mm, registration=given),
                         calibration=cal, target_mm=t)
    assert np.allclose(b.contributions["registration"], given.tre_covariance(t))


@pytest.mark.parametrize("bad", [
    pytest.param(-0.5 * np.eye(3), id="negative-definite"),
    pytest.param(np.array([[0.5, 0.4, 0.0], [-0.4, 0.5, 0.0], [0.0, 0.0, 0.5]]), id="not-symmetric"),
])
def test_robot_covariance_not_symmetric_psd_refused(tmp_path, bad):
    """A robot covariance that is no covariance (from a hand-edited registration file) is refused,
    in register() and so on reading the file, not added into the FLE covariance."""
    rng = np.random.default_rng(3)
    F = _fiducials(rng)
    cov = np.broadcast_to(bad, (12, 3, 3)).copy()
    image, base = F + rng.normal(0, 0.3, F.shape), F + rng.normal(0, 0.7, F.shape)
    with pytest.raises(RegistrationError, match="symmetric positive semi-definite"):
        register(image, base, base_covariance_mm2=cov)
    reg = register(image, base, base_covariance_mm2=np.broadcast_to(0.5 * np.eye(3), (12, 3, 3)))
    write_registration(tmp_path / "r.json", reg)
    doc = json.loads((tmp_path / "r.json").read_text())
    doc["base_covariance_mm2"] = cov.tolist()
    (tmp_path / "r.json").write_text(json.dumps(doc))
    with pytest.raises((DataFileError, RegistrationError), match="symmetric positive semi-definite"):
        read_registration(tmp_path / "r.json")
