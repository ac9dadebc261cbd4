"""Names of a package imported on first use (PEP 562), so that importing it stays light.

``import trusbot`` must not import scipy or matplotlib, and a command line tool should load
only what its command needs; yet ``trusbot.calibration.calibrate_stage`` and
``trusbot.kinematics`` should simply work. A package lists where each name lives and gets its
``__getattr__`` and ``__dir__`` from :func:`lazy_names`.
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import Any, Callable, Iterable, Mapping

__all__ = ["lazy_names"]


def lazy_names(package: str, names: Mapping[str, str] = {},
               submodules: Iterable[str] = ()) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for ``package``.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    names : mapping of str to str
        Attribute name to the relative module defining it (``{"pso": ".pso"}``).
    submodules : iterable of str
        Submodules that are attributes themselves (``"kinematics"``).

    Notes
    -----
    A name may equal the name of the submodule defining it (a function ``pso`` in ``pso.py``).
    Importing a submodule sets the package's attribute of that name to the module, which would
    then hide the function; the package's module class is therefore changed so that it keeps
    such a name for the function.
    """
    subs = frozenset(submodules)
    module = sys.modules[package]
    shadowed = frozenset(n for n, where in names.items() if where.lstrip(".") == n)
    if shadowed:
        module.__class__ = _package_keeping(shadowed)

    def __getattr__(name: str) -> Any:
        if name in subs:
            value: Any = importlib.import_module(f"{package}.{name}")
        elif name in names:
            value = getattr(importlib.import_module(names[name], package), name)
        else:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        setattr(sys.modules[package], name, value)
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(names) | subs)

    return __getattr__, __dir__


def _package_keeping(names: frozenset[str]) -> type[types.ModuleType]:
    class _Package(types.ModuleType):
        def __setattr__(self, name: str, value: Any) -> None:
            if name in names and isinstance(value, types.ModuleType):
                return  # the import system binding submodule ``name``: keep the function
            super().__setattr__(name, value)
    return _Package
