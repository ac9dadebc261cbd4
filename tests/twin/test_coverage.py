"""The predicted 95 % tip-error ellipsoid holds on twin robots (the full study: bench/uncertainty.py)."""

import numpy as np
import pytest
from scipy import stats

from trusbot.protocols import single_stage_protocol
from trusbot.twin.coverage import coverage_study, draw_truth


@pytest.mark.slow
def test_the_95_percent_ellipsoid_covers_93_to_97_percent_of_true_tips():
    # 36 robots, paper scenario (unmodeled sag, backlash, repeatability), one repetition of
    # the radial protocol to keep the test short; whole chain: true probe and needle errors
    # drawn too, MAP calibrations of the stages, the assembly and the needle driver, needle-tip
    # fiducials and registration, targets picked in the image, driven on the twin
    r = coverage_study(range(36), scenario="paper", n_targets=10,
                       stage_protocol=single_stage_protocol(repetitions=1))
    assert r.mahalanobis2.size == 360 - r.unreachable
    assert 0.93 <= r.coverage <= 0.97, r.to_dict()
    # a budget that ignored the pose scatter would fail: the true errors are far outside it
    assert np.median(r.error_mm) > 0.5 and np.median(r.radius_95_mm) > np.median(r.error_mm)


def test_drawn_truths_follow_the_tolerances():
    rng = np.random.default_rng(0)
    x = np.array([draw_truth(rng).top.as_array() for _ in range(400)])
    assert np.allclose(x.std(axis=0), [0.02, 0.02, 2.0, 1.5, 1.0, 2.0, 2.0], rtol=0.15)
    assert stats.ttest_1samp(x, 0.0).pvalue.min() > 1e-3


def test_drawn_serial_truths_follow_the_tolerances_and_keep_the_positioner():
    from trusbot.calibration import ManufacturingTolerances
    tol = ManufacturingTolerances()
    cals = [draw_truth(np.random.default_rng([i, 1]), serial_rng=np.random.default_rng([i, 2])) for i in range(400)]
    needle = np.array([c.needle.as_array() for c in cals])
    probe = np.array([c.probe.as_array() for c in cals])
    assert np.allclose(needle.std(axis=0), tol.needle_sd(), rtol=0.15)
    assert np.allclose(probe.std(axis=0), tol.probe_sd(), rtol=0.15)
    plain = draw_truth(np.random.default_rng([7, 1]))
    assert not np.any(plain.needle.as_array()) and not np.any(plain.probe.as_array())
    assert np.array_equal(plain.top.as_array(), cals[7].top.as_array())
    assert np.array_equal(plain.assembly.as_array(), cals[7].assembly.as_array())


@pytest.mark.slow
def test_sagittal_image_targets_are_covered_with_the_probe_calibrated():
    # targets picked in the probe's sagittal image: the lesion where the true probe puts the
    # image point; the probe and the needle driver calibrated on the twin (MAP), no registration
    r = coverage_study(range(36), scenario="paper", n_targets=10, targets="sagittal",
                       stage_protocol=single_stage_protocol(repetitions=1))
    assert r.mahalanobis2.size == 360 - r.unreachable
    assert 0.93 <= r.coverage <= 0.97, r.to_dict()


def test_an_uncalibrated_probe_is_not_silently_covered(monkeypatch):
    # the same robots without the serial calibrations: the budget takes the tolerances (the
    # prior the truths are drawn from), so it still covers them, with a larger radius, where
    # leaving the probe and needle out of the budget would not
    import trusbot.twin.coverage as coverage
    seeds = range(6)
    kw = dict(scenario="ideal", n_targets=6, targets="sagittal", stage_protocol=single_stage_protocol(repetitions=1))
    calibrated = coverage_study(seeds, **kw)
    prior = coverage_study(seeds, serial_calibration=False, **kw)
    assert np.median(prior.radius_95_mm) > np.median(calibrated.radius_95_mm)
    assert prior.coverage >= 0.85
    original = coverage.sources_from_calibration

    def without_serial(*args, **kwargs):
        s = original(*args, **kwargs)
        for part in ("probe", "needle"):
            s.parameter_covariance.pop(part)
        return s
    monkeypatch.setattr(coverage, "sources_from_calibration", without_serial)
    ignored = coverage_study(seeds, serial_calibration=False, **kw)
    assert ignored.coverage < 0.5, ignored.to_dict()
