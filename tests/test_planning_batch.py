"""plan_many: every feasible row equals plan() of that target; every refused row carries plan()'s message."""

import numpy as np
import pytest

from trusbot import Calibration, TrusbotError
from trusbot.planning import plan
from trusbot.planning_batch import plan_many

CAL = Calibration.paper_table5()


def _targets(n=150, seed=0):
    rng = np.random.default_rng(seed)
    # wide enough that some rows break the reach, the tilt, the depth or the probe limits
    t = np.column_stack([rng.uniform(-45, 45, n), rng.uniform(-45, 45, n), rng.uniform(-320, -60, n)])
    e = np.column_stack([rng.uniform(0.3, 1.0, n)[:, None] * t[:, :2], rng.uniform(-160, -100, n)])
    return t, e


@pytest.mark.parametrize("mode", ["vertical", "entries", "directions"])
def test_batch_rows_equal_single_plans(mode):
    t, e = _targets()
    kwargs = {}
    if mode == "entries":
        kwargs["entries"] = e
    elif mode == "directions":
        kwargs["directions"] = t - e
    batch = plan_many(t, calibration=CAL, **kwargs)
    assert batch.joints.shape == (len(t), 8) and len(batch) == len(t)
    assert batch.feasible.any() and not batch.feasible.all()
    for i in range(len(t)):
        single_kw = {}
        if mode == "entries":
            single_kw["entry"] = e[i]
        elif mode == "directions":
            single_kw["direction"] = (t - e)[i]
        try:
            p = plan(t[i], calibration=CAL, **single_kw)
        except TrusbotError as exc:
            assert not batch.feasible[i]
            assert batch.refusals[i] == str(exc)
            assert np.all(np.isnan(batch.joints[i]))
            continue
        assert batch.feasible[i] and batch.refusals[i] is None
        assert np.max(np.abs(batch.joints[i] - p.joints)) < 1e-9
        assert np.max(np.abs(batch.insertion_point_mm[i] - p.insertion_point_mm)) < 1e-9
        assert batch.depth_mm[i] == pytest.approx(p.depth_mm, abs=1e-9)
        assert batch.tilt_rad[i] == pytest.approx(p.tilt_rad, abs=1e-12)


def test_batch_with_current_picks_the_same_branches():
    t = np.column_stack([np.linspace(-10, 10, 21), np.linspace(5, -5, 21), np.full(21, -200.0)])
    current = plan([0.0, 0.0, -200.0]).joints
    batch = plan_many(t, current=current)
    for i in range(len(t)):
        assert np.max(np.abs(batch.joints[i] - plan(t[i], current=current).joints)) < 1e-9


def test_batch_rejects_malformed_input():
    with pytest.raises(TrusbotError, match="shape"):
        plan_many(np.zeros((3, 2)))
    with pytest.raises(TrusbotError, match="not both"):
        plan_many(np.zeros((1, 3)), entries=np.zeros(3), directions=np.zeros(3))
    with pytest.raises(TrusbotError, match="shape"):
        plan_many(np.zeros((2, 3)), entries=np.zeros((3, 3)))


def test_calibrated_probe_rows_are_planned_by_the_batch_itself(monkeypatch):
    # the batch wrote the design probe's closed form: a calibrated probe failed its FK check and every
    # row was planned again by plan() one by one; it now solves the calibrated probe for all rows at once
    import dataclasses

    import trusbot.planning_batch as planning_batch
    from trusbot.params import ProbeErrors

    cal = dataclasses.replace(CAL, probe=ProbeErrors.from_array([0.004, -0.003, 0.6, -0.4, 0.002, -0.002,
                                                                 0.001, 0.003, 0.5]))
    t, _ = _targets(40, seed=3)
    singles = []
    for i in range(len(t)):
        try:
            singles.append(plan(t[i], calibration=cal))
        except TrusbotError as exc:
            singles.append(exc)
    calls = []
    monkeypatch.setattr(planning_batch, "plan", lambda *a, **k: calls.append(a) or plan(*a, **k))
    batch = plan_many(t, calibration=cal)
    refused = [i for i, s in enumerate(singles) if isinstance(s, TrusbotError)]
    assert 0 < len(refused) < len(t) and len(calls) == len(refused)  # only refusals are re-planned
    for i, single in enumerate(singles):
        if isinstance(single, TrusbotError):
            assert batch.refusals[i] == str(single)
        else:
            assert np.max(np.abs(batch.joints[i] - single.joints)) < 1e-9
