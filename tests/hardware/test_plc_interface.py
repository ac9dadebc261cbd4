"""docs/plc-interface.md and trusbot.drivers.plc_interface state the same interface."""

import re
from pathlib import Path

from trusbot.drivers.plc_interface import FAULT_WATCHDOG_BIT, VARIABLES, Command, PlcError

DOC = Path(__file__).resolve().parents[2] / "docs" / "plc-interface.md"


def _rows(text):
    return {m.group(1): m for m in re.finditer(
        r"^\| `(\w+)` \| `([^`]+)` \|[^|]*\| (trusbot|PLC) \|", text, re.M)}


def test_every_variable_is_documented_with_its_type_and_writer():
    rows = _rows(DOC.read_text(encoding="utf-8"))
    assert set(rows) == {v.short for v in VARIABLES}
    for v in VARIABLES:
        assert rows[v.short].group(2) == v.plc_type, v.short
        assert rows[v.short].group(3).lower() == v.writer, v.short


def test_commands_and_errors_are_documented_with_their_values():
    text = DOC.read_text(encoding="utf-8")
    for c in Command:
        if c:
            assert re.search(rf"^\| {int(c)} \| {c.name} \|", text, re.M), c
    for e in PlcError:
        assert re.search(rf"^\| {int(e)} \| {e.name} \|", text, re.M), e
    assert f"16#{FAULT_WATCHDOG_BIT:X}" in text


def test_the_declaration_block_declares_every_variable_with_its_type():
    text = DOC.read_text(encoding="utf-8")
    block = text[text.index("VAR_GLOBAL"):text.index("END_VAR")]
    declared = dict(re.findall(r"^\s+(\w+)\s+: ([^;:]+?)(?: := [^;]+)?;", block, re.M))
    assert declared == {v.short: v.plc_type for v in VARIABLES}
