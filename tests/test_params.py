import math

import pytest

from trusbot import (AssemblyErrors, Calibration, ConfigError, RobotGeometry,
                     StageErrors, StageGeometry)


def test_defaults_are_design_values():
    g = RobotGeometry()
    assert (g.top.r_mm, g.top.d1_mm, g.top.d2_mm, g.z_t_mm, g.z_b_mm) == (66.0, 30.0, 45.0, -25.0, -130.0)
    assert [math.degrees(v) for v in g.top.delta_limits_rad] == pytest.approx([30.0, 50.0])
    assert g.needle.tip_distance_mm == 70.0 and math.degrees(g.max_tilt_rad) == pytest.approx(25.0)


@pytest.mark.parametrize("kwargs,match", [
    (dict(r_mm=-1.0), r"r_mm = -1 mm is outside \[1 mm, 300 mm\]"),
    (dict(d1_mm=float("nan")), "not a finite number"),
    (dict(delta_limits_rad=(0.9, 0.5)), "is empty"),
    (dict(delta_limits_rad=(0.5, 1.0)), "must lie inside"),
])
def test_stage_geometry_validation(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        StageGeometry(**kwargs)


def test_robot_geometry_validation():
    with pytest.raises(ConfigError, match="must lie below"):
        RobotGeometry(z_t_mm=-200.0)


def test_error_arrays_round_trip():
    e = StageErrors(*range(7))
    assert StageErrors.from_array(e.as_array()) == e
    a = AssemblyErrors(*range(6))
    assert AssemblyErrors.from_array(a.as_array()) == a
    with pytest.raises(ConfigError, match="needs 7 values, got 6"):
        StageErrors.from_array(a.as_array())


def test_table5_prints_the_paper_table5_calibration_as_the_paper_does():
    # the one rule both ways: Table 5's numbers -> a calibration -> Table 5's numbers
    from trusbot import paper
    got = Calibration.paper_table5().table5(RobotGeometry())
    for stage in ("top", "bottom"):
        assert got[stage] == pytest.approx(paper.TABLE5[stage], abs=1e-9)
    shifted = RobotGeometry(z_t_mm=-20.0)
    assert Calibration.paper_table5().table5(shifted)["top"]["z_mm"] == pytest.approx(-22.150)


def test_paper_table5_combines_tables_2_to_4():
    cal = Calibration.paper_table5()
    for stage, off, table5, table23 in ((cal.top, cal.assembly.top_offset(), (0.4381, -1.6791), (0.355, -1.752)),
                                        (cal.bottom, cal.assembly.bottom_offset(), (0.4535, 0.1635), (0.426, 0.130))):
        assert stage.dx + off[0] == pytest.approx(table5[0], abs=1e-12)
        assert stage.dy + off[1] == pytest.approx(table5[1], abs=1e-12)
        assert (stage.dx, stage.dy) == pytest.approx(table23, abs=1.01e-3)
    assert -25 + cal.assembly.dz_t == pytest.approx(-27.150)
    assert cal.top.max_length_error_mm() == pytest.approx(1.466)


# ------------------------------------- impossible mechanisms are refused (issue 10 items 6, 13)
def test_geometry_where_rho_does_not_increase_is_refused():
    import math

    import pytest

    from trusbot.errors import ConfigError
    from trusbot.params import StageGeometry
    with pytest.raises(ConfigError, match=r"ρ\(Δ\) does not increase with Δ at Δ = 30.00°"):
        StageGeometry(r_mm=5.0)
    with pytest.raises(ConfigError, match=r"must lie inside \(0°, 17.25°\)"):
        StageGeometry(r_mm=200.0)
    with pytest.raises(ConfigError, match=r"d1_mm = 0 mm is outside \[1 mm, 300 mm\]"):
        StageGeometry(d1_mm=0.0)
    StageGeometry(delta_limits_rad=(math.radians(30), math.radians(40)))  # an annulus, but valid


def test_monotone_check_agrees_with_a_sampled_rho():
    import math

    import numpy as np

    from trusbot.errors import ConfigError
    from trusbot.params import StageGeometry
    rng = np.random.default_rng(0)
    for _ in range(400):
        r, d1, d2 = rng.uniform(1, 100, 3)
        lo = rng.uniform(1, 60)
        hi = lo + rng.uniform(1, 40)
        delta = np.radians(np.linspace(lo, hi, 2000))
        s = np.sin(delta / 2)
        with np.errstate(invalid="ignore"):
            rho = r * np.cos(delta / 2) - (d1 + 2 * d2) * np.sqrt(1 - (r * s / d1) ** 2)
        possible = bool(np.all(np.isfinite(rho)) and np.all(np.diff(rho) > 0))
        try:
            StageGeometry(r, d1, d2, (math.radians(lo), math.radians(hi)))
            accepted = True
        except ConfigError:
            accepted = False
        assert accepted == possible, (r, d1, d2, lo, hi)


# ------------------------------------------------- geometry plausibility (issue 19 item 10)
def _bounded_fields():
    import dataclasses

    from trusbot.params import NeedleDriverGeometry, ProbeGeometry
    for cls in (StageGeometry, NeedleDriverGeometry, ProbeGeometry, RobotGeometry):
        for f in dataclasses.fields(cls):
            if "plausible" in f.metadata:
                yield cls, f


def test_every_geometry_value_has_a_plausible_range_holding_the_design():
    import dataclasses

    from trusbot.params import NeedleDriverGeometry, ProbeGeometry
    bounded = {(cls.__name__, f.name) for cls, f in _bounded_fields()}
    for cls in (StageGeometry, NeedleDriverGeometry, ProbeGeometry, RobotGeometry):
        for f in dataclasses.fields(cls):
            numeric = f.type in ("float", "tuple[float, float]")
            assert not numeric or (cls.__name__, f.name) in bounded or f.name == "delta_limits_rad", \
                f"{cls.__name__}.{f.name} has no plausible range"  # Δ: bounded by the singular Δ


@pytest.mark.parametrize("cls,f", [pytest.param(c, f, id=f"{c.__name__}.{f.name}") for c, f in _bounded_fields()])
def test_a_value_just_beyond_its_range_is_refused_by_name(cls, f):
    low, high, unit, _ = f.metadata["plausible"]
    default = getattr(cls(), f.name)
    for bad in (high + 0.01 * (high - low), low - 0.01 * (high - low)):
        value = (default[0], bad) if isinstance(default, tuple) and bad > high else \
            (bad, default[1]) if isinstance(default, tuple) else bad
        with pytest.raises(ConfigError, match=rf"{cls.__name__}\.{f.name}(\[\d\])? = .* is outside \["
                           r".*\], what this robot could physically be"):
            cls(**{f.name: value})


def test_plan_with_an_implausible_stroke_exits_2_and_beyond_the_stroke_exits_3(tmp_path, capsys):
    from trusbot.cli import main
    huge = tmp_path / "huge.toml"
    huge.write_text("[needle]\ninsertion_max_mm = 1e9\n")
    assert main(["plan", "--target", "0", "0", "-2000", "--config", str(huge)]) == 2
    assert "insertion_limits_mm[1] = 1e+09 mm is outside [0 mm, 300 mm]" in capsys.readouterr().err
    longest = tmp_path / "longest.toml"
    longest.write_text("[needle]\ninsertion_max_mm = 300\n")
    assert main(["plan", "--target", "0", "0", "-2000", "--config", str(longest)]) == 3
    err = capsys.readouterr().err
    assert "needle insertion of 1870.000 mm beyond T2; the stroke is [0.0, 300.0] mm" in err


@pytest.mark.parametrize("name", ["tpo", "Top", "assembly", ""])
def test_stage_names_are_refused_unless_top_or_bottom(name):
    g = RobotGeometry()
    assert (g.stage_z_mm("top"), g.stage_z_mm("bottom")) == (g.z_t_mm, g.z_b_mm)
    for ask in (g.stage_z_mm, g.stage, Calibration().stage,
                lambda n: Calibration().with_stage(n, StageErrors())):
        with pytest.raises(ConfigError, match=rf"unknown stage '{name}': expected one of top, bottom"):
            ask(name)
