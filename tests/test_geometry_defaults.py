"""One convention for default geometry arguments (README, "API conventions").

The design geometry is written in the signature, ``geometry: RobotGeometry = RobotGeometry()``:
the geometries are frozen dataclasses of floats and tuples, so the one instance made when the
function is defined cannot be changed by anyone, and ``help()`` shows the default. ``None`` only
where the default depends on another argument (the driver's own geometry).
"""

import ast
import dataclasses
import inspect
from pathlib import Path

import pytest

import trusbot
from trusbot.params import NeedleDriverGeometry, ProbeGeometry, RobotGeometry, StageGeometry

from public_api import public_callables

GEOMETRIES = (RobotGeometry, StageGeometry, ProbeGeometry, NeedleDriverGeometry)

#: Where ``None`` means "the robot's own geometry" (a default that depends on another argument).
DEPENDS_ON_ROBOT = {"trusbot.twin.experiments.run_assembly_protocol", "trusbot.igtl.brp.BRPController",
                    "trusbot.protocol_run.visit_assembly_poses"}


def _geometry_class(annotation: str):
    for cls in GEOMETRIES:
        if annotation.split(" | ")[0] == cls.__name__:
            return cls
    return None


def test_geometries_are_frozen_and_hold_only_immutable_values():
    for cls in GEOMETRIES:
        g = cls()
        assert cls.__dataclass_params__.frozen
        hash(g)  # every field hashable: floats, tuples of floats, nested frozen geometries
        with pytest.raises(dataclasses.FrozenInstanceError):
            g.__setattr__(dataclasses.fields(cls)[0].name, 0.0)


def test_every_public_geometry_default_is_the_design_instance_or_documented_none():
    checked, wrong = 0, []
    for name, obj in public_callables():
        if inspect.isclass(obj) and dataclasses.is_dataclass(obj):
            continue  # a dataclass's fields (RobotGeometry's parts use default_factory)
        try:
            params = inspect.signature(obj).parameters
        except (TypeError, ValueError):
            continue
        for p in params.values():
            cls = _geometry_class(str(p.annotation))
            if cls is None or p.default is inspect.Parameter.empty:
                continue
            checked += 1
            if p.default is None:
                if name not in DEPENDS_ON_ROBOT:
                    wrong.append(f"{name}({p.name}=None)")
            elif not (type(p.default) is cls and p.default == cls()):
                wrong.append(f"{name}({p.name}={p.default!r})")
    assert checked > 50, "the walk found too few geometry arguments to mean anything"
    assert not wrong, f"a geometry default must be the design instance (RobotGeometry() ...): {wrong}"


def test_no_module_keeps_a_private_design_constant():
    found = []
    for path in Path(trusbot.__file__).parent.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Assign) and isinstance(node.value, ast.Call) and \
                    getattr(node.value.func, "id", None) in {c.__name__ for c in GEOMETRIES} and \
                    not node.value.args and not node.value.keywords and node.col_offset == 0:
                found.append(f"{path.name}: {ast.unparse(node)}")
    assert not found, f"write the default in the signature instead: {found}"
