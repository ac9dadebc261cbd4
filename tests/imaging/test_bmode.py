"""The B-mode simulator against physics it must show, and the planes against kinematics.probe."""

import numpy as np
import pytest

from trusbot.errors import ConfigError
from trusbot.imaging import SAGITTAL, TRANSVERSE, BModeParameters, NeedleEcho, image_to_base, simulate_bmode
from trusbot.imaging.planes import project_to_plane
from trusbot.kinematics.probe import sagittal_to_base, transverse_to_base


def _line(row, off_mm=0.0, n=400):
    cols = np.arange(0.0, n, 0.5)
    return NeedleEcho(np.full_like(cols, row), cols, np.full_like(cols, off_mm))


def test_needle_fades_as_it_leaves_the_plane_within_the_elevational_beam():
    p = BModeParameters(needle_db=20.0, gain_db=-25.0, tgc_db_cm=9.0)  # far above speckle, not saturated
    levels = []
    for off in (0.0, 0.5 * p.elevation_fwhm_mm, 3.0 * p.elevation_fwhm_mm):
        img = simulate_bmode((256, 512), 0.15, needle=_line(128, off), params=p, rng=1).astype(float)
        levels.append(img[126:131, 20:380].max(axis=0).mean())
    background = simulate_bmode((256, 512), 0.15, params=p, rng=1).astype(float)[126:131, 20:380].max(axis=0).mean()
    # at half the FWHM off the plane the echo is at half amplitude: 6 dB down, in display units
    assert levels[0] > levels[1] > levels[2]
    assert levels[0] - levels[1] == pytest.approx(6.02 * 255 / p.dynamic_range_db, rel=0.2)
    assert abs(levels[2] - background) < 0.1 * (levels[0] - background)


def test_shadow_darkens_the_tissue_behind_an_in_plane_needle():
    img = simulate_bmode((400, 400), 0.15, needle=_line(100, n=200), rng=2).astype(float)
    behind, beside = img[250:350, 20:180].mean(), img[250:350, 220:380].mean()
    assert behind < beside - 10


def test_speckle_is_coarser_across_than_along_depth():
    # the PSF is wider laterally (0.9 mm) than axially (0.35 mm): so is the speckle's correlation
    img = simulate_bmode((512, 512), 0.05, rng=3).astype(float)
    img -= img.mean()

    def corr(a, axis, lag):
        return np.mean(np.take(a, range(lag, a.shape[axis]), axis) * np.take(a, range(a.shape[axis] - lag), axis))

    assert corr(img, 1, 6) / corr(img, 1, 0) > corr(img, 0, 6) / corr(img, 0, 0) + 0.2


def test_attenuation_without_gain_darkens_with_depth_and_tgc_restores_it():
    dark = simulate_bmode((600, 64), 0.15, params=BModeParameters(tgc_db_cm=0.0), rng=4).astype(float)
    flat = simulate_bmode((600, 64), 0.15, params=BModeParameters(tgc_db_cm=9.0), rng=4).astype(float)
    # 2 α f = 9 dB/cm: over 7.5 cm that is 67.5 dB without TGC, none with it
    assert dark[:100].mean() - dark[-100:].mean() > 100
    assert abs(flat[:100].mean() - flat[-100:].mean()) < 10


def test_planes_agree_with_the_probe_kinematics():
    xy = np.array([[3.0, 4.0], [50.0, 20.0]])
    for plane, to_base, plane_point in (
            (SAGITTAL, sagittal_to_base, lambda p: np.column_stack([p[:, 0], p[:, 1] + SAGITTAL.depth0_mm])),
            (TRANSVERSE, transverse_to_base,
             lambda p: np.column_stack([p[:, 0] + TRANSVERSE.lateral0_mm, p[:, 1] + TRANSVERSE.depth0_mm]))):
        got = image_to_base(xy, plane, 0.3, 20.0)
        assert np.allclose(got, to_base(plane_point(xy), 0.3, 20.0), atol=1e-12)
        rows, cols, off = project_to_plane(got, plane, 0.3, 20.0)
        assert np.allclose(np.column_stack([cols, rows]) * plane.pixel_mm, xy) and np.allclose(off, 0)


def test_bad_parameters_are_refused():
    with pytest.raises(ConfigError, match="shadow"):
        BModeParameters(shadow=2.0)
    with pytest.raises(ConfigError, match="pixel_mm"):
        simulate_bmode((10, 10), float("nan"))
