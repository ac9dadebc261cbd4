"""Every public function and method of the numeric packages documents its Parameters and Returns.

The packages of issue 22 item 7: kinematics, planning, calibration, uncertainty and the drivers.
The public API of a module is its ``__all__`` if it has one, otherwise its names that do not start
with ``_``; only what the module itself defines counts (a re-export is checked where it lives). A
class contributes its public methods, class and static methods and properties (also those it
inherits from a private base such as ``_Fitness``, which are its API), and its constructor when it
writes its own ``__init__`` (numpydoc documents that in the class docstring). A property is
documented either in its class's ``Attributes`` section (numpydoc's place for it) or by a
docstring of its own with a ``Returns`` section.

A docstring is parsed by numpydoc's own parser (:mod:`numpydoc.docscrape`). It fails when it has
no ``Parameters`` section although the callable takes arguments, when a documented parameter is
not in the signature or a signature parameter is not documented, when a parameter's description is
empty, or when it has no (or an empty) ``Returns`` section (``Yields`` for a generator) although
the callable returns something. A method without a docstring of its own inherits its base class's
(:func:`inspect.getdoc`), so an implementation of a documented interface is not written twice.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import inspect
import pkgutil
import types
from collections.abc import Iterator

import pytest
from numpydoc.docscrape import NumpyDocString

#: ``trusbot.driver`` is a deprecated alias of ``trusbot.drivers.robot_driver`` (it warns on import):
#: the interface is checked where it lives.
PACKAGES = ("trusbot.kinematics", "trusbot.drivers", "trusbot.uncertainty", "trusbot.calibration",
            "trusbot.planning", "trusbot.planning_batch")


def _modules(roots=PACKAGES) -> Iterator[types.ModuleType]:
    for root in roots:
        try:
            package = importlib.import_module(root)
        except ModuleNotFoundError as exc:  # a module that a split removed (planning_batch, say)
            if exc.name != root:
                raise
            continue
        yield package
        for info in pkgutil.walk_packages(getattr(package, "__path__", ()), root + "."):
            if any(part.startswith("_") for part in info.name.split(".")):
                continue
            try:
                yield importlib.import_module(info.name)
            except ImportError as exc:  # an optional extra (pyads) not installed
                if exc.name and exc.name.split(".")[0] != "trusbot":
                    continue
                raise


def _public_names(module: types.ModuleType) -> list[str]:
    names = getattr(module, "__all__", None)
    if names is None:
        names = [n for n in vars(module) if not n.startswith("_")]
    return list(names)


def _signature_names(func) -> list[str]:
    try:
        sig = inspect.signature(func)
    except (TypeError, ValueError):
        return []
    names = []
    for p in sig.parameters.values():
        if p.kind is p.VAR_POSITIONAL:
            names.append("*" + p.name)
        elif p.kind is p.VAR_KEYWORD:
            names.append("**" + p.name)
        else:
            names.append(p.name)
    return names


def _returns_nothing(func) -> bool:
    try:
        annotation = inspect.signature(func).return_annotation
    except (TypeError, ValueError):
        return False
    return annotation in (None, "None", type(None))


def _own_init(cls) -> bool:
    init = vars(cls).get("__init__")
    if init is None or not inspect.isfunction(init):
        return False
    # written in the class's own file: not a dataclass's generated one (compiled from a string,
    # documented by its fields) nor typing.Protocol's placeholder
    return init.__code__.co_filename == inspect.getsourcefile(cls)


def _inherited_doc(cls, attr: str) -> str | None:
    """The docstring of ``cls.attr``, or of the same attribute on the nearest base that has one."""
    for base in cls.__mro__:
        member = vars(base).get(attr)
        if member is None:
            continue
        if isinstance(member, (classmethod, staticmethod)):
            member = member.__func__
        doc = inspect.getdoc(member)
        if doc and not (isinstance(member, property) and member.__doc__ is None):
            return doc
    return None


def _attributes(cls) -> dict[str, str]:
    """name: description of the class docstring's ``Attributes`` section (numpydoc's place for properties)."""
    doc = inspect.getdoc(cls)
    if not doc:
        return {}
    try:
        parsed = NumpyDocString(doc)
    except Exception:
        return {}
    return {n.strip(): " ".join(a.desc).strip() for a in parsed["Attributes"] for n in a.name.split(",")}


@dataclasses.dataclass(frozen=True)
class Entry:
    """One public callable: its qualified name, kind ("function", "method", "property", "class")."""

    qualname: str
    kind: str
    obj: object
    doc: str | None
    owner: type | None = None


def _members(cls) -> Iterator[tuple[str, object]]:
    """The public attributes a class defines, and those it inherits from a private base of
    trusbot's (``_Fitness``: its methods are the public class's API, documented nowhere else)."""
    seen: set[str] = set()
    for base in cls.__mro__:
        if base is not cls and not (base.__name__.startswith("_") and base.__module__.startswith("trusbot.")):
            continue
        for attr, member in vars(base).items():
            if not attr.startswith("_") and attr not in seen:
                seen.add(attr)
                yield attr, member


def _callables() -> Iterator[Entry]:
    seen: set[int] = set()
    for module in _modules():
        for name in _public_names(module):
            obj = getattr(module, name, None)
            if getattr(obj, "__module__", None) != module.__name__ or id(obj) in seen:
                continue
            seen.add(id(obj))
            qual = f"{module.__name__}.{name}"
            if inspect.isfunction(inspect.unwrap(obj)):  # also behind functools.lru_cache
                yield Entry(qual, "function", obj, inspect.getdoc(obj))
            elif inspect.isclass(obj):
                if _own_init(obj):
                    yield Entry(qual, "class", obj, inspect.getdoc(obj))
                for attr, member in _members(obj):
                    if isinstance(member, (property, functools.cached_property)):
                        yield Entry(f"{qual}.{attr}", "property", member, _inherited_doc(obj, attr), obj)
                    elif isinstance(member, (classmethod, staticmethod)) or inspect.isfunction(inspect.unwrap(member)):
                        yield Entry(f"{qual}.{attr}", "method", getattr(obj, attr), _inherited_doc(obj, attr), obj)


def problems(entry: Entry) -> list[str]:
    """What the numpydoc sections of one public callable lack (empty when it is documented)."""
    kind, obj, doc = entry.kind, entry.obj, entry.doc
    if kind == "property":
        # numpydoc's place for a property: the class's Attributes section, else its own Returns
        if _attributes(entry.owner).get(entry.qualname.rsplit(".", 1)[1]):
            return []
        if not doc:
            return ["no docstring and not in the class's Attributes section"]
    if not doc:
        return ["no docstring"]
    try:
        parsed = NumpyDocString(doc)
    except Exception as exc:  # numpydoc refuses a malformed section
        return [f"numpydoc cannot parse it: {exc}"]
    found = []
    target = obj.fget if isinstance(obj, property) else getattr(obj, "func", obj)  # cached_property
    target = inspect.unwrap(target)
    if kind == "class":
        params = _signature_names(obj.__init__)[1:]
    elif kind == "property":
        params = []
    else:
        params = _signature_names(obj)
        if params and params[0] in ("self", "cls"):  # a method read off its class keeps self
            params = params[1:]
    if params:
        documented = [n.strip() for p in parsed["Parameters"] for n in p.name.split(",")]
        if not parsed["Parameters"]:
            found.append("no Parameters section")
        else:
            missing = [n for n in params if n not in documented and n.lstrip("*") not in documented]
            unknown = [n for n in documented if n not in params and "*" + n not in params
                       and "**" + n not in params]
            empty = [p.name for p in parsed["Parameters"] if not "".join(p.desc).strip()]
            if missing:
                found.append(f"Parameters lacks {', '.join(missing)}")
            if unknown:
                found.append(f"Parameters names {', '.join(unknown)}, not in the signature")
            if empty:
                found.append(f"Parameters has no description for {', '.join(empty)}")
    if kind == "class":
        return found
    if kind == "property" or not _returns_nothing(target):
        section = "Yields" if inspect.isgeneratorfunction(target) else "Returns"
        entries = parsed[section]
        if not entries:
            found.append(f"no {section} section")
        elif not all("".join(e.desc).strip() or e.type.strip() for e in entries):
            found.append(f"{section} has an entry with neither a type nor a description")
    return found


CALLABLES = list(_callables())


def test_the_public_api_is_found():
    names = {e.qualname for e in CALLABLES}
    # one of each kind, so an import or walking mistake cannot make the test below vacuous
    assert "trusbot.kinematics.stage_fk.stage_fk" in names
    assert "trusbot.kinematics.stage_ik.StageIK.reason" in names  # a property
    assert "trusbot.drivers.ads.AdsRobot" in names  # a class with its own __init__
    assert "trusbot.drivers.robot_driver.RobotDriver.move_joints" in names  # the interface
    assert "trusbot.calibration.stage_fitness_kernel.compiled_kernel" in names  # behind lru_cache
    assert any(e.kind == "class" for e in CALLABLES)
    assert any(e.kind == "property" for e in CALLABLES)
    assert len(CALLABLES) > 50


def test_every_public_callable_has_parameters_and_returns():
    offenders = [f"{e.qualname}: {'; '.join(p)}" for e in CALLABLES if (p := problems(e))]
    assert not offenders, f"{len(offenders)} public callables lack numpydoc sections:\n" + "\n".join(offenders)


def _sample(x, y=1.0, *, z=None):
    return x


@pytest.mark.parametrize("doc, expected", [
    (None, "no docstring"),
    ("Summary.", "no Parameters section"),
    ("Summary.\n\nParameters\n----------\nx : float\n    mm.\ny : float\n    mm.\n", "Parameters lacks z"),
    ("Summary.\n\nParameters\n----------\nx, y, z : float\n    mm.\nw : float\n    mm.\n",
     "Parameters names w, not in the signature"),
    ("Summary.\n\nParameters\n----------\nx, y : float\n    mm.\nz : float\n", "no description for z"),
    ("Summary.\n\nParameters\n----------\nx, y, z : float\n    mm.\n", "no Returns section"),
    ("Summary.\n\nParameters\n----------\nx, y, z : float\n    mm.\n\nReturns\n-------\n", "no Returns section"),
])
def test_the_check_names_what_is_missing(doc, expected):
    found = problems(Entry("_sample", "function", _sample, doc))
    assert any(expected in p for p in found), found


def test_the_check_passes_a_complete_docstring():
    doc = ("Summary.\n\nParameters\n----------\nx, y : float\n    mm.\nz : None\n    Unused.\n\n"
                       "Returns\n-------\nfloat\n    ``x``, mm.\n")
    assert problems(Entry("_sample", "function", _sample, doc)) == []
