"""plan() is batch-first: every row of a batch is bit-equal to the plan of that one target, and
every refused row carries the refusal plan() raises for it; the forward-kinematics check made of
the IKs' residuals is robot_fk's."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trusbot import Calibration, JointLimitError, NeedleErrors, TrusbotError, UnreachableError
from trusbot.errors import PlanCheckError, ShapeError
from trusbot.kinematics import needle_direction, robot_fk, sagittal_off_plane, transverse_off_plane
from trusbot.params import AssemblyErrors, ProbeErrors
from trusbot.planning import PLAN_CHECKS, PLAN_STATUS, Plan, check_plan, plan, plan_misses

CAL = Calibration.paper_table5()
SERIAL = dataclasses.replace(
    CAL, needle=NeedleErrors(ds0=1.2, dscale=-0.004, dtilt_a=0.003, dtilt_b=-0.002, ecc_a=0.3, ecc_b=-0.2),
    probe=ProbeErrors(0.003, -0.002, 0.4, -0.3, 0.002, 0.001, 0.003, 0.01, 0.5))
LOADED = dataclasses.replace(CAL, meta={"compliance": {"top": {"cf_x": 0.0, "cf_y": -1e-4, "c_asym": 0.2},
                                                       "bottom": {"cf_x": 3e-5, "cf_y": -3e-5, "c_asym": 0.0}}})
CALIBRATIONS = {"design": None, "table5": CAL, "serial": SERIAL, "loaded": LOADED}
FIELDS = ("joints", "t1_mm", "t2_mm", "insertion_point_mm", "direction", "tilt_rad", "depth_mm")


def _targets(n=150, seed=0):
    rng = np.random.default_rng(seed)
    # wide enough that some rows break the reach, the tilt, the depth or the probe limits
    t = np.column_stack([rng.uniform(-45, 45, n), rng.uniform(-45, 45, n), rng.uniform(-320, -60, n)])
    e = np.column_stack([rng.uniform(0.3, 1.0, n)[:, None] * t[:, :2], rng.uniform(-160, -100, n)])
    return t, e


def _single(target, **kwargs):
    """plan() of one target, or the exception it raises."""
    try:
        return plan(target, **kwargs)
    except TrusbotError as exc:
        return exc


def _assert_row_is_single(batch: Plan, i, single, cal=None):
    row = batch[i]
    assert row.joints.shape == (8,) and row.target_mm.shape == (3,)
    if isinstance(single, TrusbotError):
        assert not row.reachable and row.status != "ok"
        if cal == "loaded" and isinstance(single, PlanCheckError):
            # the deflection's Newton does not converge for these far, tilted targets (the FK check
            # refuses them): its last-bit differences (below) grow over its 20 steps
            assert row.reason.split(" by ")[0] == str(single).split(" by ")[0]
        else:
            assert row.reason == str(single)
        assert type(row.refusals[0]) is type(single)
        assert np.all(np.isnan(row.joints))
        return
    assert row.reachable and row.status == "ok" and row.reason == ""
    for name in FIELDS:
        if cal == "loaded":
            # the deflection's Newton evaluates the stage FK, whose one-pose form (sin, cos) and array
            # form (tan half-angles) differ in the last bits: close, not bit-equal
            np.testing.assert_allclose(getattr(row, name), getattr(single, name), rtol=0, atol=1e-12)
        else:  # bit-equal, not close
            assert np.array_equal(getattr(row, name), getattr(single, name)), name


@pytest.mark.parametrize("cal", CALIBRATIONS, ids=str)
@pytest.mark.parametrize("mode", ["vertical", "entries", "directions"])
def test_batch_rows_equal_single_plans(mode, cal):
    n = 60 if cal in ("serial", "loaded") else 150
    t, e = _targets(n)
    calibration = CALIBRATIONS[cal]
    kwargs, single_kw = {}, [{} for _ in range(n)]
    if mode == "entries":
        kwargs["entry"] = e
        single_kw = [{"entry": row} for row in e]
    elif mode == "directions":
        kwargs["direction"] = t - e
        single_kw = [{"direction": row} for row in t - e]
    batch = plan(t, calibration=calibration, needle_rotation_rad=0.3, **kwargs)
    assert batch.shape == (n,) and len(batch) == n and batch.joints.shape == (n, 8)
    assert batch.reachable.any() and not batch.reachable.all()
    for i in range(n):
        single = _single(t[i], calibration=calibration, needle_rotation_rad=0.3, **single_kw[i])
        _assert_row_is_single(batch, i, single, cal)


@settings(max_examples=60, deadline=None)
@given(rows=st.lists(st.tuples(st.floats(-40, 40), st.floats(-40, 40), st.floats(-300, -100),
                               st.floats(0.0, 1.2), st.floats(-170, -90)), min_size=1, max_size=6),
       cal=st.sampled_from(sorted(CALIBRATIONS)), mode=st.sampled_from(["vertical", "entry", "direction"]),
       with_current=st.booleans())
def test_property_each_row_of_a_batch_is_its_one_target_plan_exactly(rows, cal, mode, with_current):
    a = np.array(rows)
    t = a[:, :3]
    e = np.column_stack([a[:, 3:4] * t[:, :2], a[:, 4]])
    calibration = CALIBRATIONS[cal]
    extra = {"vertical": lambda x: {}, "entry": lambda x: {"entry": x},
             "direction": lambda x: {"direction": x}}[mode]
    current = plan([1.0, -2.0, -190.0]).joints if with_current else None
    batch = plan(t, calibration=calibration, current=current, **extra(e if mode == "entry" else t - e))
    for i in range(len(t)):
        single = _single(t[i], calibration=calibration, current=current,
                         **extra(e[i] if mode == "entry" else (t - e)[i]))
        _assert_row_is_single(batch, i, single, cal)
        if not isinstance(single, TrusbotError):  # plan -> FK round trip
            pose = robot_fk(single.joints, calibration=calibration)
            assert np.linalg.norm(pose.needle_tip_mm - t[i]) < (1e-6 if cal == "serial" else 1e-9)


@pytest.mark.parametrize("shape", [(), (1,), (5,), (3, 1, 2)])
def test_the_batch_has_the_targets_shape_and_equals_a_loop(shape):
    rng = np.random.default_rng(7)
    t = np.stack([rng.uniform(-12, 12, shape), rng.uniform(-12, 12, shape), rng.uniform(-215, -165, shape)], -1)
    p = plan(t, entry=[0.0, 0.0, -140.0], calibration=CAL, strict=False)
    assert p.shape == shape and p.joints.shape == shape + (8,) and np.shape(p.status) == shape
    flat = t.reshape(-1, 3)
    for i, target in enumerate(flat):
        one = plan(target, entry=[0.0, 0.0, -140.0], calibration=CAL)
        assert np.array_equal(p.joints.reshape(-1, 8)[i], one.joints)
        assert np.array_equal(np.reshape(p.depth_mm, -1)[i], one.depth_mm)


def test_one_target_is_the_batch_of_shape_empty():
    p = plan([5.0, 3.0, -200.0])
    assert p.shape == () and p.joints.shape == (8,) and isinstance(p.tilt_rad, float)
    assert p.reachable is True and p.status == "ok" and p.reason == "" and not p.refusals
    with pytest.raises(TypeError, match="no len"):
        len(p)


def test_every_check_refuses_a_batch_row_with_its_reason_and_never_raises():
    import re

    from trusbot import RobotGeometry, SingularityError, StageErrors
    from trusbot.kinematics import stage_fk
    g = RobotGeometry()
    short_probe = dataclasses.replace(g, probe=dataclasses.replace(g.probe, translation_limits_mm=(0.0, 100.0)))
    flipped = Calibration(assembly=AssemblyErrors(dz_t=-200.0))  # the needle line flips: the FK check
    short = StageErrors(dr=2.0, dd1=-1.5)  # singular Δ = 49.56°, inside the 50° limit
    near = np.radians([0.0, 49.0])
    point = stage_fk(near, errors=short)
    current = np.concatenate([[0.0, 0.0], near, near, [0.0, 0.0]])
    cases = {  # status: target, plan() keywords (the second, feasible row has entry [1, 2, -140] if any)
        "invalid input": ([0.0, 0.0, math.nan], {}),
        "tilt": ([0.0, 0.0, -200.0], {"entry": [-30.0, 0.0, -140.0]}),
        "target beyond bottom stage": ([0.0, 0.0, -120.0], {}),
        "top stage reach": ([20.0, 0.0, -200.0], {"entry": [26.0, 0.0, -140.0]}),
        "singularity": ([point[0], point[1], -200.0], {"calibration": Calibration(top=short, bottom=short),
                                                       "current": current}),
        "depth": ([0.0, 0.0, -250.0], {}),
        "probe": ([0.0, 0.0, -135.0], {"geometry": short_probe}),
        "forward-kinematics check": ([3.0, 4.0, -200.0], {"calibration": flipped}),
    }
    for status, (target, kwargs) in cases.items():
        targets = np.array([target, [1.0, 2.0, -200.0] if status != "singularity" else target])
        batch_kw = {**kwargs, **({"entry": [kwargs["entry"], [1.0, 2.0, -140.0]]} if "entry" in kwargs else {})}
        batch = plan(targets, **batch_kw)
        assert batch.status[0] == status, (status, batch.reason[0])
        with pytest.raises(TrusbotError) as info:
            plan(target, **kwargs)
        assert batch.reason[0] == str(info.value)
        assert type(batch.refusals[0]) is type(info.value)
        if status not in ("singularity", "forward-kinematics check"):  # those calibrations refuse every target
            assert batch.status[1] == "ok" and batch.reason[1] == ""
        with pytest.raises(type(info.value), match="^" + re.escape(str(info.value)) + "$"):
            plan(targets[:1], **{**kwargs, **({"entry": [kwargs["entry"]]} if "entry" in kwargs else {})},
                 strict=True)
    target, kwargs = cases["singularity"]
    assert isinstance(plan(target, strict=False, **kwargs).refusals[0], SingularityError)
    assert set(cases) | {"ok", "bottom stage reach", "joint limit"} == set(PLAN_STATUS)


def test_strict_decides_whether_a_refusal_raises():
    bad = [0.0, 0.0, -250.0]
    with pytest.raises(UnreachableError, match="beyond by 20.000 mm"):
        plan(bad)  # one target: strict by default, as every single-target caller relies on
    p = plan(bad, strict=False)
    assert p.status == "depth" and "beyond by 20.000 mm" in p.reason and np.all(np.isnan(p.joints))
    assert p.to_dict()["status"] == "depth"
    with pytest.raises(UnreachableError, match="beyond by 20.000 mm"):
        p.raise_if_refused()
    batch = plan([[1.0, 2.0, -200.0], bad])  # a batch: marked, not raised
    assert batch.reachable.tolist() == [True, False]
    with pytest.raises(UnreachableError, match="beyond by 20.000 mm"):
        plan([[1.0, 2.0, -200.0], bad], strict=True)


def test_a_needle_rotation_outside_its_limits_refuses_every_target():
    with pytest.raises(JointLimitError, match="needle_rotation_rad"):
        plan([1.0, 2.0, -200.0], needle_rotation_rad=4.0)
    batch = plan([[1.0, 2.0, -200.0], [3.0, 2.0, -190.0]], needle_rotation_rad=4.0)
    assert batch.status.tolist() == ["joint limit"] * 2


def test_batch_with_current_picks_the_same_branches():
    t = np.column_stack([np.linspace(-10, 10, 21), np.linspace(5, -5, 21), np.full(21, -200.0)])
    current = plan([0.0, 0.0, -200.0]).joints
    batch = plan(t, current=current)
    for i in range(len(t)):
        assert np.array_equal(batch.joints[i], plan(t[i], current=current).joints)


def test_malformed_calls_raise_whatever_the_strictness():
    with pytest.raises(ShapeError, match="shape"):
        plan(np.zeros((3, 2)))
    with pytest.raises(TrusbotError, match="not both"):
        plan(np.zeros((1, 3)), entry=np.zeros(3), direction=np.zeros(3))
    with pytest.raises(ShapeError, match="do not broadcast"):
        plan(np.zeros((2, 3)), entry=np.zeros((3, 3)), strict=False)
    with pytest.raises(ShapeError, match="current joints"):
        plan([0.0, 0.0, -200.0], current=np.zeros(7))
    with pytest.raises(TrusbotError, match="must be numbers"):
        plan(["a", "b", "c"])
    with pytest.raises(TrusbotError, match="to_dict"):
        plan([[1.0, 2.0, -200.0]]).to_dict()


def _reference_misses(joints, target, t1, t2, entry, cal):
    """The check of DESIGN §9 written with the full robot_fk (the planner's reference)."""
    pose = robot_fk(joints, calibration=cal)
    u = pose.needle_axis
    path = u if cal is None or cal.needle.is_zero() else needle_direction(u, cal.needle)

    def off_line(p, through, direction):
        rel = p - through
        return np.linalg.norm(rel - np.sum(rel * direction, -1, keepdims=True) * direction, axis=-1)

    probe = None if cal is None else cal.probe
    out = [np.linalg.norm(pose.needle_tip_mm - target, axis=-1), off_line(t1, pose.t2_mm, u),
           np.linalg.norm(pose.t2_mm - t2, axis=-1),
           np.abs(sagittal_off_plane(target, joints[..., 0], joints[..., 1], errors=probe)),
           np.abs(transverse_off_plane(target, joints[..., 0], joints[..., 1], errors=probe)),
           off_line(entry, pose.needle_tip_mm, path)]
    return np.stack(out, axis=-1)


@pytest.mark.parametrize("cal", CALIBRATIONS, ids=str)
def test_the_check_from_the_iks_residuals_is_robot_fks_check(cal):
    # on planned joints and on joints perturbed by up to a degree or a millimetre, so that every miss is
    # large: the misses the planner checks equal those of the full forward kinematics to 1e-9 mm
    calibration = CALIBRATIONS[cal]
    rng = np.random.default_rng(11)
    t = np.column_stack([rng.uniform(-12, 12, 40), rng.uniform(-12, 12, 40), rng.uniform(-215, -165, 40)])
    e = np.column_stack([0.7 * t[:, :2], np.full(40, -140.0)])
    p = plan(t, entry=e, calibration=calibration, needle_rotation_rad=0.5)
    assert p.reachable.all()
    for scale in (0.0, 1.0):
        q = p.joints + scale * rng.normal(0.0, 1.0, p.joints.shape) * np.array([0.02, 1, 0.02, 0.02, 0.02, 0.02, 0, 1])
        moved = dataclasses.replace(p, joints=q)
        ours = plan_misses(moved, calibration=calibration, entry=e)
        ref = _reference_misses(q, t, p.t1_mm, p.t2_mm, e, calibration)
        assert ours.shape == (40, len(PLAN_CHECKS))
        np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-9)
        if scale:
            assert np.all(ref[:, [0, 2, 3, 4]] > 1e-3)  # the perturbation is seen by every check


def test_check_plan_checks_a_batch():
    t = np.array([[5.0, 3.0, -200.0], [2.0, -3.0, -190.0]])
    p = plan(t)
    check_plan(p)
    q = p.joints.copy()
    q[1, 7] += 0.01
    with pytest.raises(PlanCheckError, match=r"tip misses the target by 0.01"):
        check_plan(dataclasses.replace(p, joints=q))


def test_plan_many_is_a_deprecated_alias():
    from trusbot.planning_batch import PlanBatch, plan_many
    t, e = _targets(20)
    with pytest.warns(DeprecationWarning, match="plan\\(\\) takes targets"):
        old = plan_many(t, entries=e, calibration=CAL)
    new = plan(t, entry=e, calibration=CAL)
    assert PlanBatch is Plan and old.status.tolist() == new.status.tolist()
    assert np.array_equal(old.joints, new.joints, equal_nan=True)
    with pytest.raises(ShapeError, match=r"\(N, 3\)"), pytest.warns(DeprecationWarning):
        plan_many(np.zeros(3))


def test_a_plan_keeps_its_own_copy_of_the_targets():
    one, many = np.array([5.0, 3.0, -200.0]), np.array([[5.0, 3.0, -200.0], [1.0, 1.0, -190.0]])
    p, b = plan(one), plan(many)
    one[0] = many[0, 0] = 99.0  # no output is a view of an input
    assert p.target_mm[0] == 5.0 and b.target_mm[0, 0] == 5.0


def test_the_misses_of_one_plan_equal_its_row_of_a_batch():
    t, e = np.array([[5.0, 3.0, -200.0], [2.0, -3.0, -190.0]]), np.array([[4.0, 2.0, -140.0], [1.0, -2.0, -140.0]])
    for cal in (None, SERIAL):
        b = plan(t, entry=e, calibration=cal)
        q = b.joints + 0.01  # every miss large
        moved = dataclasses.replace(b, joints=q)
        for i in range(2):
            one = plan_misses(dataclasses.replace(b[i], joints=q[i]), calibration=cal, entry=e[i])
            np.testing.assert_allclose(one, plan_misses(moved, calibration=cal, entry=e)[i], rtol=0, atol=1e-12)
            assert one.shape == (len(PLAN_CHECKS),) and np.all(one[:3] > 1e-3)


@pytest.mark.parametrize("entry,error,match", [
    ([[0.0, 0.0, -100.0]] * 3, ShapeError, "do not broadcast"),
    ([0.0, 0.0], ShapeError, r"shape \(3,\) or \(\.\.\., 3\)"),
    ([0.0, float("nan"), -100.0], TrusbotError, "entry must be three finite numbers")])
def test_check_plan_checks_the_entry_before_using_it(entry, error, match):
    # was: a numpy ValueError (traceback) for a shape that does not broadcast with the plan,
    # and for a NaN entry a PlanCheckError blaming the joints ("misses the entry point by nan")
    p = plan([[5.0, 3.0, -200.0], [0.0, 0.0, -200.0]])
    with pytest.raises(error, match=match) as caught:
        check_plan(p, entry=entry)
    assert not isinstance(caught.value, PlanCheckError)


def test_plan_many_refuses_non_numbers_with_a_clear_message():
    # was: numpy's "could not convert string to float" ValueError (a traceback at the CLI)
    from trusbot.planning_batch import plan_many
    with pytest.warns(DeprecationWarning), pytest.raises(TrusbotError, match="targets must be numbers"):
        plan_many([["a", "b", "c"]])
