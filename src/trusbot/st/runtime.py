"""The ST runtime: ``plc/`` parsed, compiled and instantiated, one PLC cycle per :meth:`StProgram.cycle`.

:class:`StProgram` reads the program's files (:mod:`trusbot.st.source`), compiles them
(:mod:`trusbot.st.compiler`; the compiled code is kept per set of parses, so a second PLC in a
process compiles nothing), and runs them in a namespace of their own with the library
(:mod:`trusbot.st.library`, :mod:`trusbot.st.tc2_mc2`). A failure inside the program is a
:class:`~trusbot.errors.PlcRuntimeError` that names the ST file and line.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..errors import PlcRuntimeError
from .compiler import CompiledProgram, compile_program
from .library import FUNCTIONS, StArray, Ton, copy_value, st_div, st_mod, st_not, wrap_integer
from .source import PLC_DIR, load_units, source_files
from .tc2_mc2 import NATIVE_BLOCKS, AxisRef

__all__ = ["StProgram", "compiled"]

_COMPILED: dict[tuple, CompiledProgram] = {}


def compiled(directory: Path | str = PLC_DIR) -> CompiledProgram:
    """The compiled program of ``directory`` (compiled once per content of its files)."""
    key = tuple((str(p), p.stat().st_mtime_ns, p.stat().st_size) for p in source_files(directory))
    if key not in _COMPILED:
        natives: dict[str, Any] = {"TON": Ton, **NATIVE_BLOCKS}
        _COMPILED[key] = compile_program(load_units(directory), natives)
    return _COMPILED[key]


class StProgram:
    """One instance of the PLC program: its GVLs, its programs, its library blocks.

    Parameters
    ----------
    clock_ms : callable
        The task's clock, ms (Tc2_Standard's timers read it).
    directory : path
        The program's sources (default: the repository's ``plc/``).
    """

    def __init__(self, clock_ms: Callable[[], float], directory: Path | str = PLC_DIR) -> None:
        self.program = compiled(directory)
        natives: dict[str, Callable[[], Any]] = {k.upper(): v for k, v in NATIVE_BLOCKS.items()}
        natives["TON"] = lambda: Ton(clock_ms)
        self.namespace: dict[str, Any] = {
            "StArray": StArray, "copy_value": copy_value, "wrap_integer": wrap_integer, "st_div": st_div,
            "st_mod": st_mod, "st_not": st_not, "_fn": FUNCTIONS, "_native": natives, "__name__": "trusbot_st"}
        exec(self.program.code, self.namespace)
        self.namespace["_setup"]()
        self._programs = [self.namespace[f"p_{p.lower()}"] for p in self.program.programs]

    def gvl(self, name: str) -> Any:
        """The object of GVL ``name`` (its variables are ``v_`` + lower-case name)."""
        try:
            return self.namespace[f"g_{name.lower()}"]
        except KeyError:
            raise PlcRuntimeError(f"the PLC program has no GVL {name}") from None

    def axis_refs(self) -> list[AxisRef]:
        """``GVL_Axes.aAxis[1..8]``, the program's AXIS_REFs, for linking to NC axes."""
        refs = self.gvl("GVL_Axes").v_aaxis
        if not isinstance(refs, StArray) or not all(isinstance(r, AxisRef) for r in refs.data):
            raise PlcRuntimeError("GVL_Axes.aAxis is not an ARRAY OF AXIS_REF")
        return list(refs.data)

    def cycle(self) -> None:
        """Run every PROGRAM once (one PLC cycle)."""
        try:
            for p in self._programs:
                p()
        except PlcRuntimeError as exc:
            raise PlcRuntimeError(f"{self._where(exc)}: {exc}") from None
        except (ArithmeticError, TypeError, ValueError, AttributeError, IndexError) as exc:
            raise PlcRuntimeError(f"{self._where(exc)}: {type(exc).__name__}: {exc}") from None

    def _where(self, exc: BaseException) -> str:
        """The ST file and line of the deepest generated frame of ``exc``'s traceback."""
        tb, where = exc.__traceback__, None
        while tb is not None:
            if tb.tb_frame.f_code.co_filename == "<trusbot-st>":
                where = self.program.line_map.get(tb.tb_lineno, where)
            tb = tb.tb_next
        if where is None:
            return "the PLC program"
        path, line = where
        return f"{Path(path).name}:{line}"

