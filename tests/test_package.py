"""The package as users see it: attributes, lazy imports, the names the README uses."""

import importlib
import pkgutil
import subprocess
import sys

import pytest

import trusbot


def test_every_module_is_an_attribute_of_trusbot():
    names = [m.name for m in pkgutil.iter_modules(trusbot.__path__) if not m.name.startswith("_")]
    assert {"kinematics", "calibration", "twin", "io", "protocols"} <= set(names)
    for name in names:
        assert getattr(trusbot, name) is importlib.import_module(f"trusbot.{name}")
        assert name in dir(trusbot)
    with pytest.raises(AttributeError, match="has no attribute 'kinematic'"):
        trusbot.kinematic  # noqa: B018


def test_import_trusbot_loads_neither_scipy_nor_matplotlib_nor_the_solvers():
    code = ("import sys, trusbot, trusbot.calibration as c; c.METHODS; "
            "print(sorted(m for m in ('scipy', 'matplotlib', 'trusbot.calibration.calibrate', "
            "'trusbot.calibration.least_squares') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


@pytest.mark.parametrize("package", ["trusbot", "trusbot.calibration", "trusbot.twin", "trusbot.io",
                                     "trusbot.kinematics"])
def test_every_public_name_resolves(package):
    module = importlib.import_module(package)
    missing = [n for n in module.__all__ if not hasattr(module, n)]
    assert missing == []


def test_names_users_look_for():
    from trusbot.calibration import (METHODS, design_poses, evaluate_poses, fit_lm, fit_map, infopso, pso,
                                     verify)
    assert METHODS == ("infopso", "pso", "lm", "map")
    assert all(callable(f) for f in (design_poses, evaluate_poses, fit_lm, fit_map, infopso, pso, verify))
    import trusbot.calibration.pso  # importing the module keeps the function
    assert callable(trusbot.calibration.pso)


@pytest.mark.parametrize("first", ["module", "function"])
def test_a_function_named_like_its_module_stays_the_function(first):
    code = ("import trusbot.calibration as c\n"
            + ("import trusbot.calibration.calibrate, trusbot.calibration.verify\n" if first == "module" else "")
            + "from trusbot.calibration import pso, infopso, verify\n"
            "import trusbot.calibration.pso as m\n"
            "print(callable(pso), callable(infopso), callable(verify), callable(c.pso), callable(c.verify))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["True"] * 5


def test_the_version_is_written_once():
    import importlib.metadata
    assert importlib.metadata.version("trusbot") == trusbot.__version__
    assert importlib.metadata.metadata("trusbot")["License-Expression"] == "MIT"


def test_trusbot_driver_is_a_deprecated_alias_of_drivers_robot_driver():
    from trusbot.drivers import robot_driver
    sys.modules.pop("trusbot.driver", None)
    with pytest.warns(DeprecationWarning, match="trusbot.drivers.robot_driver"):
        alias = importlib.import_module("trusbot.driver")
    assert alias.__all__ == robot_driver.__all__
    assert all(getattr(alias, name) is getattr(robot_driver, name) for name in robot_driver.__all__)
