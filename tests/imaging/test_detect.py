"""Needle detection on the twin's frames and on frames of the benchmark's own generator (bench/needle_frames.py)."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from trusbot.cli import main
from trusbot.errors import ConfigError
from trusbot.imaging import NeedleEcho, detect_needle, simulate_bmode
from trusbot.imaging.files import read_image, write_nrrd, write_png

S = 0.15


def _other_generator():
    path = Path(__file__).parents[2] / "bench" / "needle_frames.py"
    spec = importlib.util.spec_from_file_location("needle_frames", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.make_frame


def _twin_frame(seed=0, tip_col=300.0, row=200.0, slope=0.08, bend=1e-4):
    cols = np.arange(-20.0, tip_col, 0.5)
    rows = row + slope * cols + bend * cols ** 2
    frame = simulate_bmode((512, 512), S, needle=NeedleEcho(rows, cols, np.zeros_like(cols)), rng=seed)
    return frame, np.array([cols[-1], rows[-1]]) * S


def test_twin_frames_tip_within_half_a_millimetre():
    for seed, tip in ((0, 300.0), (1, 420.0), (2, 180.0)):
        frame, truth = _twin_frame(seed, tip)
        d = detect_needle(frame, S)
        assert d.found and np.hypot(*(d.tip_mm - truth)) < 0.5
        slope = 0.08 + 2e-4 * (tip - 0.5)
        true_dir = np.array([1.0, slope]) / np.hypot(1.0, slope)
        assert d.direction @ true_dir > np.cos(np.radians(2.0)) and d.confidence > 0.9


def test_left_insertion_is_the_mirror_image():
    frame, truth = _twin_frame(3, 300.0)
    d = detect_needle(frame[:, ::-1], S, "left")
    assert d.found
    assert np.hypot(d.tip_mm[0] - (511 * S - truth[0]), d.tip_mm[1] - truth[1]) < 0.5
    assert d.direction[0] < -0.98
    # the same frame read the other way: the mirror image of its detection, covariance included
    r = detect_needle(frame, S)
    flip = np.array([-1.0, 1.0])
    assert np.allclose(d.tip_mm, [511 * S - r.tip_mm[0], r.tip_mm[1]]) and np.allclose(d.direction, r.direction * flip)
    assert np.allclose(d.covariance_mm2, r.covariance_mm2 * np.outer(flip, flip))
    assert np.allclose(d.curve_points_mm(S, 5), (r.curve_points_mm(S, 5) * flip + [511 * S, 0.0]))


def test_independent_generator_frames_are_found_and_needle_free_ones_are_not():
    # frames of a generator written for the benchmark (other PSF, speckle, compression, anatomy,
    # bent needles); seed 11 was not used while setting the detector's thresholds
    make_frame = _other_generator()
    rng = np.random.default_rng(11)
    errors, false = [], 0
    for _ in range(6):
        frame, truth = make_frame(rng, needle=True, shape=(400, 400))
        d = detect_needle(frame, truth["pixel_mm"])
        errors.append(np.hypot(*(d.tip_mm - truth["tip_mm"])) if d.found else np.inf)
        free, t0 = make_frame(rng, needle=False, shape=(400, 400))
        false += detect_needle(free, t0["pixel_mm"]).found
    errors = np.array(errors)
    assert np.sum(errors < 2.0) >= 5 and np.median(errors) < 0.7
    assert false <= 1  # bench/imaging.py measures the rate on 300 frames


def test_noise_alone_is_no_needle():
    for seed in range(3):
        d = detect_needle(simulate_bmode((512, 512), S, rng=100 + seed), S)
        assert not d.found and d.tip_mm is None and d.reason


def test_bad_frames_are_refused():
    good = np.zeros((64, 64))
    with pytest.raises(ConfigError, match="non-finite"):
        detect_needle(np.full((64, 64), np.nan), S)
    with pytest.raises(ConfigError, match="pixel size"):
        detect_needle(good, -1.0)
    with pytest.raises(ConfigError, match="2-D"):
        detect_needle(np.zeros((64, 64, 2)), S)
    with pytest.raises(ConfigError, match="direction"):
        detect_needle(good, S, "up")


def test_png_round_trip_through_the_cli(tmp_path, capsys):
    frame, truth = _twin_frame(4, 350.0)
    path = write_png(tmp_path / "frame.png", frame, S)
    data, pixel = read_image(path)
    assert pixel == S and np.array_equal(data, frame)
    assert main(["detect-needle", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["found"] and np.hypot(*(np.array(out["tip_mm"]) - truth)) < 0.5
    assert np.array(out["covariance_mm2"]).shape == (2, 2) and out["direction"][0] > 0.98
    assert out["tip_mm"] == detect_needle(frame, S).tip_mm.tolist()


def test_nrrd_keeps_the_pixel_size_and_the_frame(tmp_path):
    frame, _ = _twin_frame(5)
    path = write_nrrd(tmp_path / "frame.nrrd", frame, S)
    data, pixel = read_image(path)
    assert pixel == pytest.approx(S) and np.array_equal(data, frame)


def test_cli_bad_input_exits_2_without_traceback(tmp_path, capsys):
    import nrrd
    nan = tmp_path / "nan.nrrd"
    nrrd.write(str(nan), np.full((40, 40), np.nan), {"space directions": [[S, 0, 0], [0, S, 0]],
                                                      "space": "right-anterior-superior"})
    text = tmp_path / "not.png"
    text.write_text("hello")
    frame, _ = _twin_frame(6)
    png = write_png(tmp_path / "f.png", frame, S)
    plain = tmp_path / "plain.png"
    from PIL import Image
    Image.fromarray(frame).save(plain)
    for argv in ([str(nan)], [str(text), "--pixel-mm", "0.2"], [str(png), "--pixel-mm", "0.3"],
                 [str(png), "--pixel-mm", "nan"], [str(plain)], [str(tmp_path / "missing.png"), "--pixel-mm", "0.2"]):
        assert main(["detect-needle", *argv]) == 2, argv
        err = capsys.readouterr().err
        assert "Traceback" not in err and "error" in err


def _third_generator():
    from ._other_frames import other_frame
    return other_frame


def test_a_bright_capsule_rim_alone_is_no_needle():
    # a rim 12 dB over tissue, flat over its top (a radius of 36 mm): the old detector took seeds 50 and 54
    other_frame = _third_generator()
    for seed in (50, 54):
        frame, _ = other_frame(np.random.default_rng(seed), needle=False, arc=(200, 420, 260, 12))
        d = detect_needle(frame, 0.14)
        assert not d.found and d.reason, seed


def test_a_bright_rim_beside_the_shaft_leaves_the_tip_in_place():
    # the old detector put the tip 3.4-3.8 mm off along the shaft in two of these four frames
    other_frame = _third_generator()
    errors = []
    for seed in range(4):
        frame, tip = other_frame(np.random.default_rng(seed), arc=(200, 420, 260, 12), needle_db=18)
        d = detect_needle(frame, 0.14)
        errors.append(np.hypot(*(d.tip_mm - tip)) if d.found else np.inf)
    assert sum(e < 1.0 for e in errors) >= 3, errors


def test_the_tip_covariance_covers_the_errors_on_a_third_generator():
    other_frame = _third_generator()
    z2 = []
    cases = [{}, {"angle_deg": -20, "entry": (10, 300), "length_mm": 40, "gain_db_per_mm": 0.6},
             {"needle_db": 12, "density": 0.3}]
    for seed in range(6):
        frame, tip = other_frame(np.random.default_rng(100 + seed), **cases[seed % 3])
        d = detect_needle(frame, 0.14)
        assert d.found, seed
        e = d.tip_mm - tip
        z2.append(float(e @ np.linalg.solve(d.covariance_mm2, e)))
    assert sum(z <= 5.99 for z in z2) >= 5, z2
