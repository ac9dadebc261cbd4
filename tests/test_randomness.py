"""One name for randomness (trusbot.randomness): ``rng``, an int seed or a Generator."""

import dataclasses
import inspect

import numpy as np
import pytest

from public_api import public_callables
from trusbot.calibration import InfoPSOOptions, PSOOptions, calibrate_stage, infopso, pso
from trusbot.errors import ConfigError
from trusbot.randomness import as_generator, seed_from
from trusbot.twin import VirtualRobot, seeds_for

#: Names a randomness argument must not have: the package says ``rng`` (scipy ≥ 1.15).
OTHER_NAMES = {"seed", "random_state", "random_seed", "generator"}


def _parameters(obj):
    try:
        return inspect.signature(obj).parameters
    except (TypeError, ValueError):
        return {}


def test_the_walk_sees_the_functions_that_take_randomness():
    names = {n for n, obj in public_callables() if "rng" in _parameters(obj)}
    for expected in ("trusbot.calibration.pso.pso", "trusbot.calibration.infopso.infopso",
                     "trusbot.calibration.calibrate.calibrate_stage", "trusbot.twin.robot.VirtualRobot",
                     "trusbot.twin.experiments.simulation_twin", "trusbot.report.demo.run_demo",
                     "trusbot.twin.coverage.coverage_trial", "trusbot.twin.imaging.TRUSImage.with_error"):
        assert expected in names


def test_every_public_randomness_argument_is_called_rng_and_takes_a_seed_or_a_generator():
    wrong, not_seedable = [], []
    for name, obj in public_callables():
        params = _parameters(obj)
        wrong += [f"{name}({p})" for p in params if p in OTHER_NAMES]
        if "rng" in params and not (inspect.isclass(obj) and dataclasses.is_dataclass(obj)):
            # a dataclass field ``rng`` holds a running Generator (tracker, image): its state
            annotation = str(params["rng"].annotation)
            if "RNGLike" not in annotation:
                not_seedable.append(f"{name}: rng: {annotation}")
    assert not wrong, f"randomness must be called rng: {wrong}"
    assert not not_seedable, f"rng must be typed RNGLike (int or Generator): {not_seedable}"


def test_as_generator_and_seed_from():
    g = np.random.default_rng(5)
    assert as_generator(g) is g
    assert as_generator(5).random() == np.random.default_rng(5).random()
    assert as_generator(np.int64(5)).random() == np.random.default_rng(5).random()
    assert seed_from(5) == 5 and seed_from(np.uint32(5)) == 5
    expected = int(np.random.default_rng(5).integers(2**63))
    g = np.random.default_rng(5)
    assert seed_from(g) == expected
    assert seed_from(g) != expected  # the Generator advanced: a second call gives another seed
    assert 0 <= seed_from(None) < 2**63


@pytest.mark.parametrize("bad", [True, -1, 1.5, "3", [1, 2]])
def test_rng_refuses_what_is_not_a_seed_or_a_generator(bad):
    with pytest.raises(ConfigError, match="rng"):
        as_generator(bad)
    with pytest.raises(ConfigError, match="rng"):
        seed_from(bad)


def _sphere(X):
    return np.sum((X - 0.3) ** 2, axis=1)


BOX = (np.full(3, -1.0), np.full(3, 1.0))


def test_pso_and_infopso_give_the_same_result_for_a_seed_and_its_generator():
    opts = PSOOptions(n_particles=8, max_iter=30)
    a, b = pso(_sphere, BOX, options=opts, rng=4), pso(_sphere, BOX, options=opts, rng=np.random.default_rng(4))
    np.testing.assert_array_equal(a.x, b.x)
    assert a.nfev == b.nfev and np.array_equal(a.history, b.history)
    assert not np.array_equal(pso(_sphere, BOX, options=opts, rng=5).x, a.x)  # the seed matters
    iopts = InfoPSOOptions(pso=opts, max_sweeps=2)
    c = infopso(_sphere, [[0], [1, 2]], BOX, np.ones(3), options=iopts, rng=4)
    d = infopso(_sphere, [[0], [1, 2]], BOX, np.ones(3), options=iopts, rng=np.random.default_rng(4))
    np.testing.assert_array_equal(c.x, d.x)
    assert c.history == d.history


def test_a_shared_generator_advances_between_solver_calls():
    opts = PSOOptions(n_particles=8, max_iter=5)
    g = np.random.default_rng(4)
    first, second = pso(_sphere, BOX, options=opts, rng=g), pso(_sphere, BOX, options=opts, rng=g)
    assert not np.array_equal(first.history, second.history)


def test_calibrate_stage_gives_the_same_result_for_a_seed_and_its_generator(ideal):
    from trusbot.calibration import CalibrationOptions
    options = CalibrationOptions(pso=PSOOptions(n_particles=10, max_iter=20))
    a = calibrate_stage(ideal.top, "pso", rng=2, options=options)
    b = calibrate_stage(ideal.top, "pso", rng=np.random.default_rng(2), options=options)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.history == b.history


def test_the_twin_given_a_generator_is_the_twin_of_the_seed_drawn_from_it():
    seed = seed_from(np.random.default_rng(8))
    from_generator = VirtualRobot(scenario="paper", rng=np.random.default_rng(8))
    from_seed = VirtualRobot(scenario="paper", rng=seed)
    np.testing.assert_array_equal(from_generator.read_joints(), from_seed.read_joints())
    assert not np.array_equal(VirtualRobot(scenario="paper", rng=seed + 1).read_joints(),
                              from_seed.read_joints())
    assert seeds_for(np.random.default_rng(8), "stage top") == seeds_for(seed, "stage top")


def test_the_twin_keeps_its_streams_for_an_int_seed():
    """Bit-identical to before the rename: stream k of seed s is default_rng([s, k])."""
    robot = VirtualRobot(scenario="paper", rng=3)
    assert robot.tracker.rng.random() == np.random.default_rng([3, 1]).random()
