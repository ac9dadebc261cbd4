"""Importing trusbot, its library packages and its CLI loads no heavy optional module
(scipy, matplotlib, tqdm, numba): the commands that need one import it themselves."""

import subprocess
import sys

import pytest

HEAVY = ("scipy", "matplotlib", "tqdm", "numba")


@pytest.mark.parametrize("modules", [
    "trusbot", "trusbot.cli", "trusbot.calibration", "trusbot.kinematics", "trusbot.planning",
    "trusbot.twin", "trusbot.workspace", "trusbot.io",
])
def test_import_loads_no_heavy_module(modules):
    code = (f"import sys, {modules}; "
            f"print(' '.join(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_informative_command_runs_without_scipy_or_matplotlib(tmp_path):
    code = ("import sys; from trusbot.cli import main; rc = main(['informative']); "
            f"print(rc, ' '.join(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=tmp_path)
    assert out.stdout.strip().splitlines()[-1] == "0"
