"""The fast stage kernels (tangent half-angle FK, one-branch algebraic IK, chunks, threads)
agree with the reference formulas of DESIGN.md §3 and the paper's eq. (1) as printed."""

import numpy as np
import pytest

from trusbot import Calibration, StageErrors, StageGeometry
from trusbot.kinematics import chunks
from trusbot.kinematics.stage_fk import _fk_reference, stage_fk
from trusbot.kinematics.stage_ik import stage_ik

TRUE_TOP = Calibration.paper_table5().top
ODD = StageErrors(dtheta1=0.03, dtheta2=-0.02, dr=1.5, dd1=-0.8, dd2=0.6, dx=1.2, dy=-0.7)


def eq1_literal(theta1, theta2, d1=30.0, d2=45.0, r=66.0):
    c = 1 - np.cos(theta2 - theta1)
    k = (d1 + 2 * d2) * np.sqrt(1 - r**2 / (2 * d1**2) * c) / np.sqrt(2 * c)
    return np.stack([r / 2 * (np.cos(theta1) + np.cos(theta2)) - k * (np.sin(theta2) - np.sin(theta1)),
                     r / 2 * (np.sin(theta1) + np.sin(theta2)) + k * (np.cos(theta2) - np.cos(theta1))],
                    axis=-1)


def _joints(n, seed=0, lo=30.0, hi=50.0):
    rng = np.random.default_rng(seed)
    th1 = rng.uniform(-np.pi, np.pi, n)
    return np.stack([th1, th1 + np.radians(rng.uniform(lo, hi, n))], axis=-1)


@pytest.mark.parametrize("errors", [None, TRUE_TOP, ODD])
def test_tan_half_fk_agrees_with_the_reference_formula(errors):
    q = _joints(5000, seed=1)
    assert np.max(np.abs(stage_fk(q, errors=errors) - _fk_reference(q, errors=errors))) < 1e-12


def test_tan_half_fk_equals_eq1_as_printed():
    q = _joints(5000, seed=2)
    assert np.max(np.abs(stage_fk(q) - eq1_literal(q[:, 0], q[:, 1]))) < 1e-12


def test_tan_half_fk_at_psi_where_tan_is_infinite():
    # ψ/2 = ±π/2 makes tan(ψ/2) ~ 1e16: the identity must still give ρ·(−1, 0)
    delta = np.radians(40.0)
    q = np.array([[np.pi - delta / 2, np.pi + delta / 2], [-np.pi - delta / 2, -np.pi + delta / 2]])
    assert np.max(np.abs(stage_fk(q) - _fk_reference(q))) < 1e-12


@pytest.mark.parametrize("batch", [(), (1,), (5,), (3, 1, 2)])
def test_fast_fk_and_ik_keep_batch_shapes(batch):
    q = _joints(int(np.prod(batch, dtype=int)), seed=3).reshape(batch + (2,))
    p = stage_fk(q, errors=TRUE_TOP)
    assert p.shape == batch + (2,)
    sol = stage_ik(p, errors=TRUE_TOP)
    assert sol.joints.shape == batch + (2,)
    assert sol.reachable.shape == sol.branch.shape == sol.delta_rad.shape == batch
    assert np.max(np.abs(stage_fk(sol.joints, errors=TRUE_TOP) - p), initial=0.0) < 1e-9


def test_fk_impossible_geometry_still_nan():
    q = np.radians([[0.0, 40.0]])
    bad = StageErrors(dr=30.0)
    assert np.all(np.isnan(stage_fk(q, errors=bad)))
    assert np.all(np.isnan(_fk_reference(q, errors=bad)))


@pytest.mark.parametrize("branch", ["negative", "positive"])
@pytest.mark.parametrize("errors", [TRUE_TOP, ODD])
def test_one_branch_ik_agrees_with_the_two_branch_reference(branch, errors):
    rng = np.random.default_rng(4)
    radius = rng.uniform(0.0, 36.0, 4000)
    angle = rng.uniform(-np.pi, np.pi, 4000)
    p = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)
    fast = stage_ik(p, errors=errors, branch=branch, strict=False)
    # with `current` given, stage_ik takes the reference path (both branches, Newton on Δ)
    ref = stage_ik(p, errors=errors, branch=branch, strict=False, current=np.radians([0.0, 40.0]))
    assert np.array_equal(fast.reachable, ref.reachable)
    assert np.array_equal(fast.branch, ref.branch)
    ok = fast.reachable
    assert ok.any() and not ok.all()
    assert np.max(np.abs(fast.joints[ok] - ref.joints[ok])) < 1e-12
    assert np.max(np.abs(fast.delta_rad[ok] - ref.delta_rad[ok])) < 1e-12
    assert np.all(np.isnan(fast.joints[~ok])) and np.all(np.isnan(fast.delta_rad[~ok]))
    assert np.max(np.abs(stage_fk(fast.joints[ok], errors=errors) - p[ok])) < 1e-11


def test_chunked_and_threaded_evaluation_equals_one_piece(monkeypatch):
    n = chunks.THREAD_MIN_POINTS + 12345  # several chunks, and a ragged last one
    q = _joints(n, seed=5)
    threaded = stage_fk(q, errors=ODD)
    sol_threaded = stage_ik(threaded, errors=ODD, strict=False)
    monkeypatch.setenv("TRUSBOT_THREADS", "1")
    monkeypatch.setattr(chunks, "CHUNK_POINTS", n)
    one = stage_fk(q, errors=ODD)
    sol_one = stage_ik(threaded, errors=ODD, strict=False)
    assert np.array_equal(threaded, one)
    assert np.array_equal(sol_threaded.joints, sol_one.joints, equal_nan=True)


def test_kernel_exception_in_a_worker_reaches_the_caller():
    def kernel(a, out):
        raise RuntimeError("boom")
    a = np.zeros((chunks.THREAD_MIN_POINTS * 2, 2))
    with pytest.raises(RuntimeError, match="boom"):
        chunks.map_chunks(kernel, a.shape[0], (a,), (np.empty_like(a),), threads=2)


def test_non_contiguous_and_integer_joints():
    q = _joints(200, seed=6)
    strided = np.asfortranarray(q)[::2]
    assert np.max(np.abs(stage_fk(strided) - _fk_reference(strided))) < 1e-12
    ints = np.array([[-1, 0], [2, 3]])  # Δ = 1 rad: within reach of this geometry
    geo = StageGeometry(r_mm=40.0)
    assert np.max(np.abs(stage_fk(ints, geo) - _fk_reference(ints.astype(float), geo))) < 1e-12


def test_geometry_other_than_design():
    geo = StageGeometry(r_mm=70.0, d1_mm=33.0, d2_mm=40.0)
    q = _joints(1000, seed=7)
    assert np.max(np.abs(stage_fk(q, geo, ODD) - _fk_reference(q, geo, ODD))) < 1e-12
