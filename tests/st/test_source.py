"""plc/ through a real IEC 61131-3 parser (blark), and checked against trusbot's own statement
of the interface (drivers.plc_interface) and of the robot (its limits, speeds, home pose)."""

import shutil
from pathlib import Path

import pytest

pytest.importorskip("blark")

from trusbot.drivers.plc_interface import VARIABLES, Command, PlcError
from trusbot.errors import ConfigError, PlcSourceError
from trusbot.params import RobotGeometry, StageGeometry
from trusbot.sim.st_plc import StPlc, config_mismatches
from trusbot.st.compiler import StType
from trusbot.st.runtime import StProgram, compiled
from trusbot.st.source import PLC_DIR, SUFFIXES, load_units, parse_file, source_files
from trusbot.twin.robot import VirtualRobot


def test_every_plc_file_parses():
    files = source_files()
    assert {p.suffix for p in files} == {".TcPOU", ".TcGVL", ".TcDUT"}
    units = load_units()
    assert {u.path for u in units} == set(files)  # each file gives at least one declaration
    kinds = {type(u.declaration).__name__ for u in units}
    assert kinds == {"Program", "FunctionBlock", "Function", "GlobalVariableDeclarations", "DataTypeDeclaration"}
    assert all(u.body is not None for u in units if type(u.declaration).__name__ in ("Program", "FunctionBlock",
                                                                                     "Function"))


@pytest.mark.parametrize("broken, line", [
    ("IF bHeld1 AND bHeld2 THEN", None),       # the END_IF now closes nothing: the line of END_IF
    ("F_Slack := fResolution1 + fResolution2;", None),
])
def test_a_syntax_error_names_the_file_and_line(tmp_path, broken, line):
    src = PLC_DIR / "F_Slack.TcPOU"
    text = src.read_text()
    lines = text.splitlines()
    at = next(i for i, t in enumerate(lines, 1) if broken in t)
    bad = tmp_path / "F_Slack.TcPOU"
    bad.write_text(text.replace(broken, broken.replace(" THEN", " THEN THEN").replace(" + ", " + * ")))
    with pytest.raises(PlcSourceError, match=r"F_Slack\.TcPOU:(\d+):\d+: syntax error") as err:
        parse_file(bad)
    assert err.value.path == bad and err.value.line == at, (str(err.value), at)


def test_a_broken_copy_of_the_directory_fails_with_its_file(tmp_path):
    copy = tmp_path / "plc"
    shutil.copytree(PLC_DIR, copy)
    (copy / "GVL_Io.TcGVL").write_text((copy / "GVL_Io.TcGVL").read_text().replace(": BOOL;", ": BOOL :=;"))
    with pytest.raises(PlcSourceError, match=r"GVL_Io\.TcGVL:\d+"):
        load_units(copy)


def test_a_directory_without_sources_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="holds no PLC source file"):
        source_files(tmp_path)
    with pytest.raises(ConfigError, match="no PLC source directory"):
        source_files(tmp_path / "none")
    assert ".TcPOU" in SUFFIXES


def _type_text(t: StType) -> str:
    if t.kind == "array":
        assert t.elem is not None
        return f"ARRAY[{t.lo}..{t.hi}] OF {_type_text(t.elem)}"
    if t.kind == "string":
        return f"STRING({t.length})"
    return t.name


def test_gvl_trusbot_declares_exactly_the_interface():
    gvl = compiled().gvls["GVL_TRUSBOT"]
    assert {k: _type_text(t) for k, t in gvl.items()} == {v.short.upper(): v.plc_type for v in VARIABLES}
    program = StProgram(lambda: 0.0)
    g = program.gvl("GVL_Trusbot")
    assert g.v_ninterfaceversion == 1 and g.v_fwatchdogtimeouts == 1.0  # the document's initial values


def test_the_enumerations_are_the_interfaces_command_words_and_error_ids():
    from trusbot.st.compiler import _Compiler  # the enumerations as the compiler read them
    c = _Compiler(load_units(), {})
    assert c.enums["E_TRUSBOTCOMMAND"] == {m.name: int(m) for m in Command}
    assert c.enums["E_TRUSBOTERROR"] == {m.name: int(m) for m in PlcError}


def test_gvl_config_holds_the_robots_numbers():
    assert config_mismatches(StProgram(lambda: 0.0), VirtualRobot(rng=0)) == []


def test_a_robot_with_other_limits_is_refused_by_the_st_plc():
    narrow = RobotGeometry(top=StageGeometry(delta_limits_rad=(0.55, 0.85)))
    robot = VirtualRobot(narrow, rng=0)
    assert any("fDeltaTopMin" in m for m in config_mismatches(StProgram(lambda: 0.0), robot))
    with pytest.raises(ConfigError, match=r"GVL_Config does not hold this robot's numbers.*fDeltaTopMin"):
        StPlc(robot)


def test_the_source_that_runs_is_the_source_that_ships():
    """The runtime's program is compiled from the files of plc/ (a changed file is a changed program)."""
    program = compiled()
    files = {Path(p) for p, _ in program.line_map.values()}
    assert files <= set(source_files()) and PLC_DIR / "MAIN.TcPOU" in files
