"""InfoPSO's stopping rules: the paper's (parameters unchanged) and ours (adds no-gain, seeding)."""

import numpy as np
import pytest

from trusbot.calibration.infopso import InfoPSOOptions, infopso
from trusbot.calibration.pso import PSOOptions
from trusbot.errors import ConfigError


def _flat_in_x1(X):
    # x1 does not change the fitness: a valley like the stage's unidentifiable combination
    return (X[:, 0] - 0.3) ** 2


_BOUNDS = (np.array([-1.0, -1.0]), np.array([1.0, 1.0]))
_PSO = PSOOptions(n_particles=8, max_iter=40, patience=5, xtol=1e-2)


def test_paper_rule_keeps_sweeping_while_a_flat_parameter_wanders():
    res = infopso(_flat_in_x1, [[0], [1]], _BOUNDS, np.ones(2), rng=1,
                  options=InfoPSOOptions(pso=_PSO, max_sweeps=4, rule="paper"))
    assert res.nit == 4 and not res.success
    assert res.x[0] == pytest.approx(0.3, abs=0.05)


def test_trusbot_rule_stops_when_a_sweep_gains_nothing():
    res = infopso(_flat_in_x1, [[0], [1]], _BOUNDS, np.ones(2), rng=1,
                  options=InfoPSOOptions(pso=_PSO, max_sweeps=4, rule="trusbot"))
    assert res.success and res.nit < 4
    assert res.x[0] == pytest.approx(0.3, abs=0.05)


def test_unknown_rule_is_refused():
    with pytest.raises(ConfigError, match="rule 'fast'"):
        InfoPSOOptions(rule="fast")
