"""The geometry file (io/geometry_file.py): read, every key kept, every wrong file refused by name."""

import math

import pytest

from trusbot import DataFileError
from trusbot.io.geometry_file import GEOMETRY_KEYS, geometry_from_mapping, read_geometry
from trusbot.params import RobotGeometry


def test_toml_loading(tmp_path):
    p = tmp_path / "g.toml"
    p.write_text("[top]\ndelta_max_deg = 48\n[assembly]\nz_b_mm = -128\n[probe]\naxis_y_mm = -50\n")
    g = read_geometry(p)
    assert math.degrees(g.top.delta_limits_rad[1]) == pytest.approx(48.0)
    assert g.z_b_mm == -128 and g.probe.axis_xy_mm == (0.0, -50.0)


@pytest.mark.parametrize("toml,match", [
    ("[tops]\n", r"unknown section \[tops\]"),
    ("[top]\nradius = 3\n", "unknown key 'radius'"),
    ("[top]\nr_mm = 0\n", r"r_mm = 0 mm is outside \[1 mm, 300 mm\]"),
    ("[top\n", "not valid TOML"),
    ("[top]\nr_mm = true\n", "is not a number"),
    ("top = 3\n", r"\[top\] must be a table"),
    ("[needle]\ninsertion_max_mm = 1e9\n", r"insertion_limits_mm\[1\] = 1e\+09 mm is outside \[0 mm, 300 mm\]"),
    ("[needle]\ninsertion_min_mm = -50\n", r"insertion_limits_mm\[0\] = -50 mm is outside \[0 mm, 300 mm\]"),
    ("[probe]\ntranslation_min_mm = -1e6\ntranslation_max_mm = 1e6\n",
     r"translation_limits_mm\[0\] = -1e\+06 mm is outside \[-300 mm, 300 mm\]"),
    ("[probe]\nrotation_min_deg = -720\nrotation_max_deg = 720\n",
     r"rotation_limits_rad\[0\] = -12.5664 rad \(-720°\) is outside \[-3.14159 rad \(-180°\)"),
    ("[planning]\nmax_tilt_deg = 89.9\n", r"max_tilt_rad = 1.56905 rad \(89.9°\) is outside .*\(45°\)\]"),
    ("[top]\nr_mm = 1e5\nd1_mm = 1e5\n", r"StageGeometry.r_mm = 100000 mm is outside \[1 mm, 300 mm\]"),
    ("[assembly]\nz_t_mm = -25\nz_b_mm = -26\n", "must lie at least 10 mm apart"),
    ("[planning]\ninsertion_plane_z_mm = -1e7\n", "insertion_plane_z_mm = -1e\\+07 mm is outside"),
])
def test_implausible_geometry_files_are_refused(tmp_path, toml, match):
    path = tmp_path / "g.toml"
    path.write_text(toml)
    with pytest.raises(DataFileError, match=match):
        read_geometry(path)


def test_every_key_reaches_the_geometry(tmp_path):
    # each key set to a value unlike its default must change the geometry that is read
    base = RobotGeometry()
    values = {"r_mm": 60.0, "d1_mm": 28.0, "d2_mm": 44.0, "delta_min_deg": 31.0, "delta_max_deg": 49.0,
              "z_t_mm": -26.0, "z_b_mm": -131.0, "insertion_min_mm": 1.0, "insertion_max_mm": 150.0,
              "tip_distance_mm": 60.0, "axis_x_mm": 1.0, "axis_y_mm": -44.0, "tip_z_mm": -181.0,
              "sagittal_offset_mm": 5.0, "transverse_offset_mm": -61.0, "rotation_min_deg": -80.0,
              "rotation_max_deg": 80.0, "translation_min_mm": -1.0, "translation_max_mm": 99.0,
              "max_tilt_deg": 20.0, "insertion_plane_z_mm": -141.0, "min_singularity_margin_deg": 1.5}
    for section, keys in GEOMETRY_KEYS.items():
        for key in sorted(keys):
            g = geometry_from_mapping({section: {key: values[key]}}, source="g.toml")
            assert g != base, f"[{section}] {key} was not read"


@pytest.mark.parametrize("toml", ['[robot]\nid = "my robot"\n', '[robot]\nname = "trus-1"\n', 'robot = 3\n'])
def test_bad_robot_section_refused_on_every_read(tmp_path, toml):
    """``[robot]`` is part of the file: refused by read_geometry itself, so also when --robot-id
    is given (the CLI then never asked config_robot_id, and a wrong [robot] passed)."""
    import argparse

    from trusbot.cli._common import geometry
    p = tmp_path / "g.toml"
    p.write_text(toml)
    with pytest.raises(DataFileError, match="robot"):
        read_geometry(p)
    with pytest.raises(DataFileError, match="robot"):
        geometry(argparse.Namespace(config=str(p), robot_id="trus-1"))
