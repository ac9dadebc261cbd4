"""The public API as tests see it: every public function and class of every public module."""

import importlib
import inspect
import pkgutil

import trusbot


def public_callables():
    """(qualified name, callable) for every public function and class of every public module."""
    seen = set()
    for info in pkgutil.walk_packages(trusbot.__path__, "trusbot."):
        if any(part.startswith("_") for part in info.name.split(".")[1:]):
            continue
        try:
            module = importlib.import_module(info.name)
        except ImportError:  # an optional extra (pyads, numba) not installed
            continue
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name, None)
            if (inspect.isfunction(obj) or inspect.isclass(obj)) and id(obj) not in seen:
                seen.add(id(obj))
                yield f"{obj.__module__}.{obj.__qualname__}", obj
                if inspect.isclass(obj):
                    for attr, member in vars(obj).items():
                        if inspect.isfunction(member) and not attr.startswith("_") or \
                                isinstance(member, classmethod):
                            yield f"{obj.__module__}.{obj.__qualname__}.{attr}", getattr(obj, attr)
