"""The ST program compiled to Python: blark's parse tree of ``plc/`` turned into Python source.

Each PROGRAM and FUNCTION_BLOCK becomes a class whose ``__call__`` is its body, each FUNCTION a
class whose ``__call__`` takes its inputs and returns its value, each GVL an object, each
enumeration its constants. The generated code is compiled once (:func:`compile_program`) and
run in a namespace of its own per PLC (:class:`~trusbot.st.runtime.StProgram`), so two PLCs in
one process share nothing.

The subset of IEC 61131-3 (TwinCAT 3's dialect) that compiles: PROGRAM, FUNCTION_BLOCK,
FUNCTION; VAR, VAR_INPUT, VAR_OUTPUT, VAR_IN_OUT, VAR_GLOBAL (CONSTANT); the elementary types
(BOOL, the integers, REAL, LREAL, STRING(n), TIME), one-dimensional ARRAYs, enumerations with
values, function block instances (the program's and the library's: Tc2_Standard's TON,
Tc2_MC2's blocks and AXIS_REF); assignment, IF/ELSIF/ELSE, CASE (values, ranges), FOR, WHILE,
REPEAT, EXIT, CONTINUE, RETURN, function block calls with ``:=`` and ``=>``; the operators and
the standard functions of :mod:`trusbot.st.library`. Anything else is a
:class:`~trusbot.errors.PlcSourceError` at its file and line, never a silent guess.

Semantics kept: identifiers are case-insensitive; an integer assignment wraps to its type's
width; arrays are assigned by value; an array index outside its bounds stops the task
(:class:`~trusbot.errors.PlcRuntimeError`, with the ST file and line).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from types import CodeType
from typing import Any

from ..errors import PlcSourceError
from .library import CONSTANTS, FUNCTIONS, INTEGER_BITS
from .source import Unit

__all__ = ["StType", "CompiledProgram", "compile_program"]

_REALS = {"REAL", "LREAL"}


@dataclass(frozen=True)
class StType:
    """A declared type: ``kind`` one of bool, int, real, string, time, enum, array, fb, native."""

    kind: str
    name: str
    length: int = 0
    lo: int = 0
    hi: int = 0
    elem: StType | None = None


@dataclass
class _Pou:
    name: str
    kind: str  # program, fb, function
    unit: Unit
    vars: dict[str, tuple[StType, str, Any]] = field(default_factory=dict)  # lower -> (type, section, init)
    order: list[str] = field(default_factory=list)  # inputs in declaration order
    ret: StType | None = None


@dataclass
class _Gvl:
    name: str
    unit: Unit
    constant: bool
    vars: dict[str, tuple[StType, Any]] = field(default_factory=dict)


@dataclass(frozen=True)
class CompiledProgram:
    """The compiled program: its Python code and what the runtime needs to know of it.

    Attributes
    ----------
    code : CodeType
        Defines the classes and ``_setup()``, which instantiates the GVLs and programs.
    source : str
        The generated Python (for reading; line numbers map through ``line_map``).
    line_map : dict
        Generated line -> (ST file, ST line).
    programs : tuple of str
        The PROGRAMs, upper case (the task calls them in this order).
    gvls : dict
        GVL name (upper) -> {variable name (upper): StType}.
    """

    code: CodeType
    source: str
    line_map: dict[int, tuple[Path, int]]
    programs: tuple[str, ...]
    gvls: dict[str, dict[str, StType]]


def _ident(token) -> str:
    return str(token)


def _py(name: str) -> str:
    return "v_" + name.lower()


class _Compiler:
    def __init__(self, units: list[Unit], natives: dict[str, Any]) -> None:
        import blark.transform as tf
        self.tf = tf
        self.natives = {k.upper(): v for k, v in natives.items()}
        self.enums: dict[str, dict[str, int]] = {}
        self.enum_base: dict[str, str] = {}
        self.pous: dict[str, _Pou] = {}
        self.gvls: dict[str, _Gvl] = {}
        self.lines: list[str] = []
        self.line_map: dict[int, tuple[Path, int]] = {}
        self._tmp = 0
        self.unit: Unit | None = None
        for u in units:
            self._declare(u)

    # ------------------------------------------------------------------ errors
    def error(self, node, reason: str):
        line = None
        meta = getattr(node, "meta", None)
        if meta is not None and getattr(meta, "line", None):
            line = meta.line
        path = self.unit.path if self.unit is not None else "plc"
        return PlcSourceError(path, f"{reason} (not in the ST subset trusbot runs)"
                              if reason.startswith("unsupported") else reason, line=line)

    # ------------------------------------------------------------------ declarations
    def _declare(self, u: Unit) -> None:
        tf = self.tf
        self.unit = u
        d = u.declaration
        if isinstance(d, tf.DataTypeDeclaration):
            decl = d.declaration
            if not isinstance(decl, tf.EnumeratedTypeDeclaration):
                raise self.error(d, f"unsupported data type {type(decl).__name__}")
            name = _ident(decl.name).upper()
            values: dict[str, int] = {}
            nxt = 0
            for v in decl.init.spec.values:
                if v.value is not None:
                    nxt = self.const(v.value)
                values[_ident(v.name).upper()] = nxt
                nxt += 1
            self.enums[name] = values
            base = decl.init.spec.type_name if decl.init.spec is not None else None
            self.enum_base[name] = str(base).upper() if base else "INT"
        elif isinstance(d, tf.GlobalVariableDeclarations):
            name = u.path.stem
            gvl = _Gvl(name, u, bool(d.attrs and "constant" in str(d.attrs).lower()))
            self.gvls[name.upper()] = gvl
        elif isinstance(d, (tf.FunctionBlock, tf.Program, tf.Function)):
            kind = {tf.FunctionBlock: "fb", tf.Program: "program", tf.Function: "function"}[type(d)]
            name = _ident(d.name)
            if name.upper() in self.pous:
                raise self.error(d, f"{name} is declared twice")
            self.pous[name.upper()] = _Pou(name, kind, u)
        else:
            raise self.error(d, f"unsupported declaration {type(d).__name__}")

    def resolve_declarations(self) -> None:
        """Variables of every GVL and POU (after every type name is known)."""
        tf = self.tf
        for gvl in self.gvls.values():
            self.unit = gvl.unit
            for item in gvl.unit.declaration.items:
                typ = self.type_of(item.init)
                init = getattr(item.init, "value", None)
                for var in item.spec.variables:
                    gvl.vars[_ident(var.name if hasattr(var, "name") else var).lower()] = (typ, init)
        sections = {tf.InputDeclarations: "input", tf.OutputDeclarations: "output",
                    tf.InputOutputDeclarations: "inout", tf.VariableDeclarations: "var",
                    tf.TemporaryVariableDeclarations: "var"}
        for pou in self.pous.values():
            self.unit = pou.unit
            d = pou.unit.declaration
            if pou.kind == "function":
                if d.return_type is None:
                    raise self.error(d, f"FUNCTION {pou.name} has no return type")
                pou.ret = self.type_of(tf.TypeInitialization(spec=d.return_type, value=None))
            for block in d.declarations:
                section = sections.get(type(block))
                if section is None:
                    raise self.error(block, f"unsupported declaration block {type(block).__name__}")
                if getattr(block, "attrs", None) and "constant" in str(block.attrs).lower():
                    section = "constant"
                for item in block.items:
                    typ = self.type_of(item.init)
                    init = getattr(item.init, "value", None)
                    for dv in item.variables:
                        var = _ident(dv.variable.name if hasattr(dv, "variable") else dv.name)
                        pou.vars[var.lower()] = (typ, section, init)
                        if section == "input":
                            pou.order.append(var.lower())

    def type_of(self, init) -> StType:
        tf = self.tf
        if isinstance(init, tf.ArrayTypeInitialization):
            spec = init.spec
            if len(spec.subranges) != 1:
                raise self.error(init, "unsupported multi-dimensional ARRAY")
            sub = spec.subranges[0]
            lo, hi = self.const(sub.start), self.const(sub.stop)
            elem_spec = spec.type
            if isinstance(elem_spec, tf.DataType):
                elem = self.named_type(str(elem_spec.type_name), init)
            else:
                elem = self.spec_type(elem_spec, init)
            return StType("array", "ARRAY", lo=lo, hi=hi, elem=elem)
        spec = getattr(init, "spec", None)
        if spec is None:
            raise self.error(init, f"unsupported declaration {type(init).__name__}")
        return self.spec_type(spec, init)

    def spec_type(self, spec, node) -> StType:
        tf = self.tf
        if isinstance(spec, tf.StringTypeSpecification):
            length = 80 if spec.length is None else self.const(spec.length.length)
            if str(spec.type_name).upper() != "STRING":
                raise self.error(node, f"unsupported string type {spec.type_name}")
            return StType("string", "STRING", length=length)
        if isinstance(spec, tf.IndirectSimpleSpecification):
            if spec.indirection is not None:
                raise self.error(node, "unsupported POINTER or REFERENCE type")
            typ = self.spec_type(spec.type, node)
            params = spec.init_parameters or []
            if typ.kind == "string" and len(params) == 1 and params[0].name is None:  # STRING(n) of a FUNCTION
                return StType("string", "STRING", length=self.const(params[0].value))
            if params:
                raise self.error(node, f"unsupported initialisation parameters of {typ.name}")
            return typ
        if isinstance(spec, tf.SimpleSpecification):
            t = spec.type
            if isinstance(t, tf.StringTypeSpecification):
                return self.spec_type(t, node)
            return self.named_type(str(t), node)
        raise self.error(node, f"unsupported type {type(spec).__name__}")

    def named_type(self, name: str, node) -> StType:
        n = name.upper()
        if n == "BOOL":
            return StType("bool", n)
        if n in INTEGER_BITS:
            return StType("int", n)
        if n in _REALS:
            return StType("real", n)
        if n == "TIME":
            return StType("time", n)
        if n == "STRING":
            return StType("string", n, length=80)
        if n in self.enums:
            return StType("enum", n)
        if n in self.pous and self.pous[n].kind == "fb":
            return StType("fb", n)
        if n in self.natives:
            return StType("native", n)
        raise self.error(node, f"unknown type {name}")

    # ------------------------------------------------------------------ constants
    def const(self, e) -> int:
        """An integer constant expression (array bounds, string lengths, enum values)."""
        tf = self.tf
        if isinstance(e, tf.Integer):
            return int(str(e.value).replace("_", ""), e.base)
        if isinstance(e, tf.ParenthesizedExpression):
            return self.const(e.expr)
        if isinstance(e, tf.UnaryOperation) and str(e.op) == "-":
            return -self.const(e.expr)
        raise self.error(e, f"unsupported constant expression {e}")

    # ------------------------------------------------------------------ code
    def emit(self, depth: int, text: str, node=None) -> None:
        self.lines.append("    " * depth + text)
        meta = getattr(node, "meta", None)
        line = getattr(meta, "line", None) if meta is not None else None
        if line and self.unit is not None:
            self.line_map[len(self.lines)] = (self.unit.path, line)

    def tmp(self) -> str:
        self._tmp += 1
        return f"_t{self._tmp}"

    def default(self, typ: StType, init, node) -> str:
        """Python expression of a variable's initial value."""
        if typ.kind == "array":
            assert typ.elem is not None
            n = typ.hi - typ.lo + 1
            if init is not None:
                values = self.array_values(init)
                if len(values) > n:
                    raise self.error(node, f"{len(values)} initial values for {n} elements")
                rest = [self.default(typ.elem, None, node)] * (n - len(values))
                return f"StArray({typ.lo}, [{', '.join(values + rest)}])"
            return f"StArray({typ.lo}, [{self.default(typ.elem, None, node)} for _ in range({n})])"
        if typ.kind == "fb":
            return f"P_{typ.name}()"
        if typ.kind == "native":
            return f"_native[{typ.name!r}]()"
        if init is not None:
            return self.coerce(typ, self.expr(init, None))
        if typ.kind == "bool":
            return "False"
        if typ.kind in ("int", "time"):
            return "0"
        if typ.kind == "enum":
            return str(next(iter(self.enums[typ.name].values()), 0))
        if typ.kind == "real":
            return "0.0"
        if typ.kind == "string":
            return "''"
        raise self.error(node, f"no default for {typ.name}")

    def array_values(self, init) -> list[str]:
        tf = self.tf
        out: list[str] = []
        if isinstance(init, tf.ArrayInitialization):
            for el in init.elements:
                values = self.array_values(el.element)
                count = 1 if el.count is None else self.const(el.count)
                out.extend(values * count)
            return out
        return [self.expr(init, None)]

    def coerce(self, typ: StType | None, code: str) -> str:
        """``code`` as a value of ``typ`` (wrapped integer, float, truncated string, copied array)."""
        if typ is None:
            return f"copy_value({code})"
        if typ.kind == "enum":
            return f"wrap_integer({code}, {self.enum_base.get(typ.name, 'INT')!r})"
        if typ.kind == "string":
            return f"({code})[:{typ.length}]"
        template = _COERCE.get(typ.kind)
        return code if template is None else template.format(code=code, name=typ.name)

    # ------------------------------------------------------------------ variables
    def var(self, v, pou: _Pou | None, *, lvalue: bool = False) -> tuple[str, StType | None]:
        """Python code of a variable reference and its type (None: a library block's pin)."""
        tf = self.tf
        if isinstance(v, tf.SimpleVariable):
            return self.simple(v, pou, lvalue=lvalue)
        if not isinstance(v, tf.MultiElementVariable):
            raise self.error(v, f"unsupported variable {type(v).__name__}")
        if v.dereferenced or v.name.dereferenced:
            raise self.error(v, "unsupported pointer dereference")
        base = _ident(v.name.name)
        elements = list(v.elements)
        upper = base.upper()
        local = pou is not None and base.lower() in pou.vars
        if not local and upper in self.gvls:
            gvl = self.gvls[upper]
            first = elements.pop(0) if elements else None
            if not isinstance(first, tf.FieldSelector):
                raise self.error(v, f"{base} is a GVL: name one of its variables ({base}.name)")
            field_name = _ident(first.field.name).lower()
            if field_name not in gvl.vars:
                raise self.error(v, f"{base} has no variable {first.field.name}")
            if lvalue and gvl.constant:
                raise self.error(v, f"{base}.{first.field.name} is a constant")
            code = f"g_{gvl.name.lower()}.{_py(field_name)}"
            typ: StType | None = gvl.vars[field_name][0]
        elif not local and (upper in self.enums or _library_enum(upper)):
            if len(elements) != 1 or not isinstance(elements[0], tf.FieldSelector):
                raise self.error(v, f"{base} is an enumeration: {base}.VALUE")
            member = _ident(elements[0].field.name).upper()
            values = self.enums.get(upper) or _library_enum(upper)
            if member not in values:
                raise self.error(v, f"{base} has no value {elements[0].field.name}")
            return repr(values[member]), StType("enum", upper) if upper in self.enums else StType("int", "DINT")
        else:
            code, typ = self.simple(v.name, pou, lvalue=lvalue)
        for el in elements:
            if isinstance(el, tf.FieldSelector):
                if el.dereferenced:
                    raise self.error(v, "unsupported pointer dereference")
                pin = _ident(el.field.name).lower()
                code += f".{_py(pin)}"
                if typ is not None and typ.kind == "fb":
                    callee = self.pous[typ.name]
                    if pin not in callee.vars:
                        raise self.error(v, f"{callee.name} has no pin {el.field.name}")
                    section = callee.vars[pin][1]
                    if section not in ("input", "output", "inout") and not lvalue:
                        raise self.error(v, f"{callee.name}.{el.field.name} is internal to the block")
                    typ = callee.vars[pin][0]
                elif typ is not None and typ.kind == "native":
                    typ = None
                elif typ is not None:
                    raise self.error(v, f"{el.field.name}: {typ.name} has no fields")
            elif isinstance(el, tf.SubscriptList):
                if el.dereferenced:
                    raise self.error(v, "unsupported pointer dereference")
                for sub in el.subscripts:
                    code += f"[{self.expr(sub, pou)}]"
                    if typ is not None:
                        if typ.kind != "array":
                            raise self.error(v, f"{typ.name} is not an array")
                        typ = typ.elem
            else:
                raise self.error(v, f"unsupported element {type(el).__name__}")
        return code, typ

    def simple(self, v, pou: _Pou | None, *, lvalue: bool) -> tuple[str, StType | None]:
        name = _ident(v.name)
        low = name.lower()
        if pou is not None and low in pou.vars:
            typ, section, _ = pou.vars[low]
            if lvalue and section == "constant":
                raise self.error(v, f"{name} is a constant")
            return f"self.{_py(low)}", typ
        if pou is not None and pou.kind == "function" and low == pou.name.lower():
            return f"self.{_py(low)}", pou.ret
        if lvalue:
            raise self.error(v, f"unknown variable {name}")
        if name.upper() in CONSTANTS:
            return repr(CONSTANTS[name.upper()]), None
        raise self.error(v, f"unknown identifier {name}")

    # ------------------------------------------------------------------ expressions
    def expr(self, e, pou: _Pou | None) -> str:
        tf = self.tf
        if isinstance(e, tf.Boolean):
            return "True" if str(e.value).upper() == "TRUE" else "False"
        if isinstance(e, tf.Integer):
            value = int(str(e.value).replace("_", ""), e.base)
            if e.type_name is not None and str(e.type_name).upper() in _REALS:
                return repr(float(value))
            return str(value)
        if isinstance(e, tf.Real):
            return repr(float(str(e.value).replace("_", "")))
        if isinstance(e, tf.String):
            return repr(_st_string_literal(str(e.value), self, e))
        if isinstance(e, tf.Duration):
            return str(_duration_ms(e))
        if isinstance(e, (tf.SimpleVariable, tf.MultiElementVariable)):
            return self.var(e, pou)[0]
        if isinstance(e, tf.ParenthesizedExpression):
            return f"({self.expr(e.expr, pou)})"
        if isinstance(e, tf.UnaryOperation):
            op = str(e.op).upper()
            inner = self.expr(e.expr, pou)
            if op == "NOT":
                return f"st_not({inner})"
            if op in ("-", "+"):
                return f"({op}{inner})"
            raise self.error(e, f"unsupported operator {op}")
        if isinstance(e, tf.BinaryOperation):
            op = str(e.op).upper()
            a, b = self.expr(e.left, pou), self.expr(e.right, pou)
            if op in _BINARY:
                return f"({a} {_BINARY[op]} {b})"
            if op == "/":
                return f"st_div({a}, {b})"
            if op == "MOD":
                return f"st_mod({a}, {b})"
            if op == "AND_THEN":
                return f"({a} and {b})"
            if op == "OR_ELSE":
                return f"({a} or {b})"
            raise self.error(e, f"unsupported operator {op}")
        if isinstance(e, tf.FunctionCall):
            return self.call(e, pou)
        raise self.error(e, f"unsupported expression {type(e).__name__}")

    def call(self, e, pou: _Pou | None) -> str:
        tf = self.tf
        if not isinstance(e.name, tf.SimpleVariable):
            raise self.error(e, "unsupported call of a method or through a reference")
        name = _ident(e.name.name)
        upper = name.upper()
        positional: list[str] = []
        named: list[str] = []
        for p in e.parameters:
            if isinstance(p, tf.OutputParameterAssignment):
                raise self.error(e, f"{name}: output assignments (=>) are for function block calls")
            value = self.expr(p.value, pou)
            if p.name is None:
                if named:
                    raise self.error(e, f"{name}: a positional argument after a named one")
                positional.append(value)
            else:
                named.append(f"{_py(_ident(p.name.name))}={value}")
        if upper in self.pous and self.pous[upper].kind == "function":
            callee = self.pous[upper]
            if len(positional) > len(callee.order):
                raise self.error(e, f"{name} takes {len(callee.order)} inputs, not {len(positional)}")
            return f"f_{upper.lower()}({', '.join(positional + named)})"
        if upper in FUNCTIONS:
            if named:
                raise self.error(e, f"{name}: the standard functions take positional arguments")
            return f"_fn[{upper!r}]({', '.join(positional)})"
        raise self.error(e, f"unknown function {name}")

    # ------------------------------------------------------------------ statements
    def block(self, statements, pou: _Pou, depth: int) -> None:
        start = len(self.lines)
        for s in statements:
            self.statement(s, pou, depth)
        if len(self.lines) == start:
            self.emit(depth, "pass")

    def statement(self, s, pou: _Pou, depth: int) -> None:
        tf = self.tf
        if isinstance(s, tf.AssignmentStatement):
            value = self.expr(s.expression, pou)
            for target in reversed(s.variables):
                code, typ = self.var(target, pou, lvalue=True)
                self.emit(depth, f"{code} = {self.coerce(typ, value)}", s)
                value = code
        elif isinstance(s, tf.FunctionCallStatement):
            self.call_statement(s, pou, depth)
        elif isinstance(s, tf.IfStatement):
            self.emit(depth, f"if {self.expr(s.if_expression, pou)}:", s)
            self.block(s.statements.statements if s.statements else [], pou, depth + 1)
            for clause in s.else_ifs:
                self.emit(depth, f"elif {self.expr(clause.if_expression, pou)}:", clause)
                self.block(clause.statements.statements if clause.statements else [], pou, depth + 1)
            if s.else_clause is not None:
                self.emit(depth, "else:")
                self.block(s.else_clause.statements.statements if s.else_clause.statements else [], pou, depth + 1)
        elif isinstance(s, tf.CaseStatement):
            t = self.tmp()
            self.emit(depth, f"{t} = {self.expr(s.expression, pou)}", s)
            first = True
            for case in s.cases:
                tests = []
                for m in case.matches:
                    if isinstance(m, tf.Subrange):
                        tests.append(f"{self.expr(m.start, pou)} <= {t} <= {self.expr(m.stop, pou)}")
                    else:
                        tests.append(f"{t} == {self.expr(m, pou)}")
                self.emit(depth, f"{'if' if first else 'elif'} {' or '.join(tests)}:", case)
                self.block(case.statements.statements if case.statements else [], pou, depth + 1)
                first = False
            if s.else_clause is not None:
                if first:
                    self.emit(depth, "if True:")
                else:
                    self.emit(depth, "else:")
                self.block(s.else_clause.statements.statements if s.else_clause.statements else [], pou,
                           depth + 1)
        elif isinstance(s, tf.ForStatement):
            code, typ = self.var(s.control, pou, lvalue=True)
            step = self.expr(s.step, pou) if s.step is not None else "1"
            lo, hi = self.expr(s.from_, pou), self.expr(s.to, pou)
            t = self.tmp()
            self.emit(depth, f"{t} = {step}", s)
            self.emit(depth, f"for {code} in range({lo}, {hi} + (1 if {t} > 0 else -1), {t}):", s)
            self.block(s.statements.statements if s.statements else [], pou, depth + 1)
        elif isinstance(s, tf.WhileStatement):
            self.emit(depth, f"while {self.expr(s.expression, pou)}:", s)
            self.block(s.statements.statements if s.statements else [], pou, depth + 1)
        elif isinstance(s, tf.RepeatStatement):
            self.emit(depth, "while True:", s)
            self.block(s.statements.statements if s.statements else [], pou, depth + 1)
            self.emit(depth + 1, f"if {self.expr(s.expression, pou)}:")
            self.emit(depth + 2, "break")
        elif isinstance(s, tf.ReturnStatement):
            self.emit(depth, "return", s)
        elif isinstance(s, tf.ExitStatement):
            self.emit(depth, "break", s)
        elif isinstance(s, tf.ContinueStatement):
            self.emit(depth, "continue", s)
        elif isinstance(s, tf.NoOpStatement):
            self.emit(depth, "pass", s)
        else:
            raise self.error(s, f"unsupported statement {type(s).__name__}")

    def call_statement(self, s, pou: _Pou, depth: int) -> None:
        tf = self.tf
        name = s.name
        if isinstance(name, tf.SimpleVariable) and (pou is None or _ident(name.name).lower() not in pou.vars):
            upper = _ident(name.name).upper()
            if upper in FUNCTIONS or (upper in self.pous and self.pous[upper].kind == "function"):
                self.emit(depth, self.call(s, pou), s)
                return
        code, typ = self.var(name, pou)
        if typ is None or typ.kind not in ("fb", "native"):
            raise self.error(s, f"{name} is not a function block instance")
        callee = self.pous.get(typ.name) if typ.kind == "fb" else None
        inouts = ({k for k, (_, sec, _) in callee.vars.items() if sec == "inout"} if callee is not None
                  else {p.lower() for p in getattr(self.natives[typ.name], "INOUTS", ())})
        t = self.tmp()
        self.emit(depth, f"{t} = {code}", s)
        outputs = []
        for p in s.parameters:
            if p.name is None:
                raise self.error(s, f"{name}: a function block call names its inputs (Pin := value)")
            pin = _ident(p.name.name).lower()
            if callee is not None and pin not in callee.vars:
                raise self.error(s, f"{callee.name} has no pin {p.name.name}")
            if isinstance(p, tf.OutputParameterAssignment):
                outputs.append((pin, p))
                continue
            value = self.expr(p.value, pou)
            if pin in inouts:
                self.emit(depth, f"{t}.{_py(pin)} = {value}", s)
            else:
                ptype = callee.vars[pin][0] if callee is not None else None
                self.emit(depth, f"{t}.{_py(pin)} = {self.coerce(ptype, value)}", s)
        self.emit(depth, f"{t}()", s)
        for pin, p in outputs:
            target, ttype = self.var(p.value, pou, lvalue=True)
            value = f"{t}.{_py(pin)}"
            if p.inverted:
                value = f"st_not({value})"
            self.emit(depth, f"{target} = {self.coerce(ttype, value)}", s)

    # ------------------------------------------------------------------ classes
    def generate(self) -> str:
        self.resolve_declarations()
        for gvl in self.gvls.values():
            self.unit = gvl.unit
            self.emit(0, f"class G_{gvl.name}:")
            self.emit(1, "def __init__(self):")
            for var, (typ, init) in gvl.vars.items():
                self.emit(2, f"self.{_py(var)} = {self.default(typ, init, gvl.unit.declaration)}")
            if not gvl.vars:
                self.emit(2, "pass")
        for pou in self.pous.values():
            self.unit = pou.unit
            self.pou_class(pou)
        self.unit = None
        self.emit(0, "def _setup():")
        names = [f"g_{g.name.lower()}" for g in self.gvls.values()]
        names += [f"f_{p.name.lower()}" for p in self.pous.values() if p.kind == "function"]
        names += [f"p_{p.name.lower()}" for p in self.pous.values() if p.kind == "program"]
        if names:
            self.emit(1, f"global {', '.join(names)}")
        for g in self.gvls.values():
            self.emit(1, f"g_{g.name.lower()} = G_{g.name}()")
        for p in self.pous.values():
            if p.kind == "function":
                self.emit(1, f"f_{p.name.lower()} = P_{p.name.upper()}()")
        for p in self.pous.values():
            if p.kind == "program":
                self.emit(1, f"p_{p.name.lower()} = P_{p.name.upper()}()")
        self.emit(1, "return None")
        return "\n".join(self.lines) + "\n"

    def pou_class(self, pou: _Pou) -> None:
        d = pou.unit.declaration
        self.emit(0, f"class P_{pou.name.upper()}:", d)
        if pou.kind == "function":
            params = [f"{_py(var)}=None" for var in pou.order]
            self.emit(1, f"def __call__(self, {', '.join(params)}):" if params else "def __call__(self):")
            for var, (typ, section, init) in pou.vars.items():
                default = self.default(typ, init, d)
                if section == "input":
                    self.emit(2, f"self.{_py(var)} = {default} if {_py(var)} is None else "
                                 f"{self.coerce(typ, _py(var))}")
                else:
                    self.emit(2, f"self.{_py(var)} = {default}")
            assert pou.ret is not None
            self.emit(2, f"self.{_py(pou.name)} = {self.default(pou.ret, None, d)}")
            self.emit(2, "self._body()")
            self.emit(2, f"return self.{_py(pou.name)}")
        else:
            self.emit(1, "def __init__(self):")
            for var, (typ, section, init) in pou.vars.items():
                value = "None" if section == "inout" else self.default(typ, init, d)  # a reference, set by the call
                self.emit(2, f"self.{_py(var)} = {value}")
            if not pou.vars:
                self.emit(2, "pass")
            self.emit(1, "def __call__(self):")
            self.emit(2, "self._body()")
        self.emit(1, "def _body(self):")
        self.block(pou.unit.body.statements if pou.unit.body is not None else [], pou, 2)


#: How an assignment makes a value of a kind (an integer wraps to its width, an array is copied).
_COERCE = {"int": "wrap_integer({code}, {name!r})", "real": "float({code})", "bool": "bool({code})",
           "time": "int({code})", "array": "copy_value({code})"}
_BINARY = {"+": "+", "-": "-", "*": "*", "**": "**", "AND": "&", "OR": "|", "XOR": "^", "=": "==", "<>": "!=",
           "<": "<", ">": ">", "<=": "<=", ">=": ">="}


def _library_enum(name: str) -> dict[str, int]:
    prefix = f"{name}."
    return {k[len(prefix):]: v for k, v in CONSTANTS.items() if k.startswith(prefix)}


def _st_string_literal(token: str, compiler: _Compiler, node) -> str:
    """The text of an ST string literal: quotes removed, ``$`` escapes decoded."""
    body = token[1:-1]
    out, i = [], 0
    escapes = {"$": "$", "'": "'", "L": "\n", "N": "\n", "P": "\f", "R": "\r", "T": "\t"}
    while i < len(body):
        ch = body[i]
        if ch != "$":
            out.append(ch)
            i += 1
            continue
        nxt = body[i + 1:i + 2].upper()
        if nxt in escapes:
            out.append(escapes[nxt])
            i += 2
        elif len(body) >= i + 3 and all(c in "0123456789ABCDEFabcdef" for c in body[i + 1:i + 3]):
            out.append(chr(int(body[i + 1:i + 3], 16)))
            i += 3
        else:
            raise compiler.error(node, f"bad escape in string {token}")
    return "".join(out)


def _duration_ms(e) -> int:
    total = 0.0
    for value, scale in ((e.days, 86400000), (e.hours, 3600000), (e.minutes, 60000), (e.seconds, 1000),
                         (e.milliseconds, 1)):
        if value is not None:
            total += float(str(value).replace("_", "")) * scale
    return int(-total if e.negative else total)


def compile_program(units: list[Unit], natives: dict[str, Any]) -> CompiledProgram:
    """Compile the parsed program (:func:`trusbot.st.source.load_units`) to Python.

    Parameters
    ----------
    units : list of Unit
    natives : dict
        The library's function block and structure types by name (``TON``, ``MC_Power``,
        ``AXIS_REF`` ...): their names declare them; the runtime gives their factories.

    Raises
    ------
    PlcSourceError
        Where the program uses what the runtime does not implement (file and line).
    """
    c = _Compiler(units, natives)
    text = c.generate()
    try:
        code = compile(text, "<trusbot-st>", "exec")
    except SyntaxError as exc:  # a compiler defect, not the program's: say where it came from
        where = c.line_map.get(exc.lineno or 0)
        raise PlcSourceError(where[0] if where else "plc", f"generated Python does not compile: {exc.msg}",
                             line=where[1] if where else None) from None
    gvls = {g.name.upper(): {k.upper(): t for k, (t, _) in g.vars.items()} for g in c.gvls.values()}
    programs = tuple(p.name.upper() for p in c.pous.values() if p.kind == "program")
    return CompiledProgram(code, text, c.line_map, programs, gvls)
