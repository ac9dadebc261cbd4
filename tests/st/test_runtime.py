"""The ST runtime's semantics against IEC 61131-3's, on small programs written for the test."""

import pytest

pytest.importorskip("blark")

from trusbot.errors import PlcRuntimeError, PlcSourceError
from trusbot.st.runtime import StProgram

GVL = """<?xml version="1.0" encoding="utf-8"?>
<TcPlcObject Version="1.1.0.1" ProductVersion="3.1.4024.12">
  <GVL Name="GVL_Out" Id="{00000000-0000-0000-0000-000000000001}">
    <Declaration><![CDATA[{attribute 'qualified_only'}
VAR_GLOBAL
    nU : UDINT;
    nI : INT;
    fR : LREAL;
    aA : ARRAY[1..3] OF DINT;
    aB : ARRAY[1..3] OF DINT;
    s : STRING(80);
    sShort : STRING(5);
    n : DINT;
    b : BOOL;
END_VAR
]]></Declaration>
  </GVL>
</TcPlcObject>
"""


def _program(tmp_path, body, *, decl="", extra=""):
    (tmp_path / "GVL_Out.TcGVL").write_text(GVL)
    (tmp_path / "MAIN.st").write_text(f"PROGRAM MAIN\nVAR\n    k : INT;\n{decl}\nEND_VAR\n{body}\nEND_PROGRAM\n{extra}")
    clock = {"ms": 0.0}
    program = StProgram(lambda: clock["ms"], tmp_path)
    return program, program.gvl("GVL_Out"), clock


def test_integers_wrap_to_their_width(tmp_path):
    p, g, _ = _program(tmp_path, "GVL_Out.nU := GVL_Out.nU - 1;\nGVL_Out.nI := 32767;\nGVL_Out.nI := GVL_Out.nI + 1;")
    p.cycle()
    assert (g.v_nu, g.v_ni) == (2**32 - 1, -32768)
    p.cycle()
    assert g.v_nu == 2**32 - 2


def test_division_truncates_integers_and_not_reals(tmp_path):
    p, g, _ = _program(tmp_path, "GVL_Out.n := -7 / 2;\nGVL_Out.nI := 7 MOD -2;\nGVL_Out.fR := 7.0 / 2;")
    p.cycle()
    assert (g.v_n, g.v_ni, g.v_fr) == (-3, 1, 3.5)


def test_arrays_are_assigned_by_value(tmp_path):
    p, g, _ = _program(tmp_path, "GVL_Out.aB[2] := 7;\nGVL_Out.aA := GVL_Out.aB;\nGVL_Out.aB[2] := 9;")
    p.cycle()
    assert (g.v_aa[2], g.v_ab[2]) == (7, 9)


def test_an_index_out_of_bounds_stops_the_task_naming_the_line(tmp_path):
    p, _, _ = _program(tmp_path, "k := 4;\nGVL_Out.aA[k] := 1;")
    with pytest.raises(PlcRuntimeError, match=r"MAIN\.st:7: array index 4 outside \[1\.\.3\]"):
        p.cycle()


def test_control_flow(tmp_path):
    body = """GVL_Out.n := 0;
FOR k := 10 TO 1 BY -3 DO
    GVL_Out.n := GVL_Out.n * 100 + k;
END_FOR
CASE GVL_Out.n MOD 7 OF
    0, 1: GVL_Out.nI := 1;
    2..5: GVL_Out.nI := 2;
ELSE
    GVL_Out.nI := 3;
END_CASE
k := 0;
WHILE TRUE DO
    k := k + 1;
    IF k >= 5 THEN
        EXIT;
    END_IF
END_WHILE
REPEAT
    k := k + 10;
UNTIL k > 30
END_REPEAT
GVL_Out.aA[1] := k;"""
    p, g, _ = _program(tmp_path, body)
    p.cycle()
    assert g.v_n == 10070401  # 10, 7, 4, 1
    assert g.v_ni == {0: 1, 1: 1, 2: 2, 3: 2, 4: 2, 5: 2}.get(10070401 % 7, 3)
    assert g.v_aa[1] == 35


def test_strings(tmp_path):
    p, g, _ = _program(tmp_path, "GVL_Out.s := CONCAT('it$'s ', '$$5');\nGVL_Out.sShort := GVL_Out.s;\n"
                                 "GVL_Out.n := LEN(GVL_Out.s);")
    p.cycle()
    assert (g.v_s, g.v_sshort, g.v_n) == ("it's $5", "it's ", 7)


def test_a_function_block_keeps_its_state_and_gives_its_outputs(tmp_path):
    fb = """FUNCTION_BLOCK FB_Count
VAR_INPUT
    nStep : DINT;
END_VAR
VAR_OUTPUT
    nTotal : DINT;
END_VAR
nTotal := nTotal + nStep;
END_FUNCTION_BLOCK
FUNCTION F_Twice : DINT
VAR_INPUT
    n : DINT;
END_VAR
F_Twice := 2 * n;
END_FUNCTION
"""
    p, g, _ = _program(tmp_path, "fbCount(nStep := F_Twice(3), nTotal => GVL_Out.n);", decl="    fbCount : FB_Count;",
                       extra=fb)
    for _ in range(3):
        p.cycle()
    assert g.v_n == 18


def test_ton_runs_on_the_tasks_clock(tmp_path):
    p, g, clock = _program(tmp_path, "fbT(IN := TRUE, PT := T#1S500MS);\nGVL_Out.b := fbT.Q;\n"
                                     "GVL_Out.n := TIME_TO_DINT(fbT.ET);", decl="    fbT : TON;")
    p.cycle()
    clock["ms"] = 1499.0
    p.cycle()
    assert (g.v_b, g.v_n) == (False, 1499)
    clock["ms"] = 1500.0
    p.cycle()
    assert (g.v_b, g.v_n) == (True, 1500)


@pytest.mark.parametrize("body, decl, match", [
    ("GVL_Out.n := nMissing;", "", r"MAIN\.st:6: unknown identifier nMissing"),
    ("GVL_Out.n := 1;", "    p : POINTER TO INT;", r"MAIN\.st:4: unsupported POINTER"),
    ("GVL_Out.nQ := 1;", "", r"MAIN\.st:6: GVL_Out has no variable nQ"),
])
def test_what_the_runtime_does_not_implement_is_refused_with_its_place(tmp_path, body, decl, match):
    with pytest.raises(PlcSourceError, match=match):
        _program(tmp_path, body, decl=decl)
