"""The README works as written: its shell blocks run as printed, in order, in a new folder.

Then the user's guide (docs/guide.md), which goes on in the same folder. ``make test`` is the
one README command not run here: it is the run this test is part of (``.ci/run`` calls it);
``make demo`` runs, as printed, in a copy of the Makefile (slow: the whole demo).
"""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
BIN = Path(sys.executable).parent  # the venv's bin, where the trusbot script is


def _blocks(page: Path) -> list[str]:
    return re.findall(r"^```sh\n(.*?)^```", page.read_text(encoding="utf-8"), re.M | re.S)


def _run(block: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", "COLUMNS": "100"}
    env.pop("TRUSBOT_DEBUG", None)
    return subprocess.run(["bash", "-euo", "pipefail", "-c", block], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=600)


def _make_block() -> str:
    [block] = [b for b in _blocks(ROOT / "README.md") if b.lstrip().startswith("make ")]
    return block


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """The README's shell blocks but the make block, run in order in a new folder."""
    folder = tmp_path_factory.mktemp("readme")
    blocks = [b for b in _blocks(ROOT / "README.md") if b != _make_block()]
    assert blocks, "the README has no sh block"
    results = [_run(block, folder) for block in blocks]
    return folder, blocks, results


def test_every_readme_command_runs_as_printed(session):
    folder, blocks, results = session
    for block, r in zip(blocks, results):
        assert r.returncode == 0, f"README block failed (exit {r.returncode}):\n{block}\nstderr:\n{r.stderr[-2000:]}"
        assert "Traceback" not in r.stderr


def test_the_readme_session_plans_with_the_serial_calibration(session):
    folder, _, results = session
    out = results[-1].stdout
    # the issue: step 5 planned with cal.json (no needle) instead of the serial calibration
    assert "cal-serial.json (robot trus-1" in out and "needle (covariance)" in out
    assert "reduction" in out and "calibration: cal.json (robot trus-1" in out
    for name in ("cal-top.json", "cal-stages.json", "cal.json", "cal-serial.json"):
        assert (folder / name).is_file()


def test_the_readme_commands_name_each_output_once():
    # no command writes a file an earlier command wrote (the refused '--params cal.json --out cal.json')
    outs = []
    for block in _blocks(ROOT / "README.md"):
        outs += re.findall(r"--out (\S+)", block)
    assert len(outs) == len(set(outs)), outs


def test_the_readme_make_block_names_the_two_commands_and_ci_runs_make_test():
    lines = [line.split("#")[0].strip() for line in _make_block().splitlines() if line.strip()]
    assert lines == ["make demo", "make test"]
    ci = (ROOT / ".ci" / "run").read_text()
    assert re.search(r"^make test$", ci, re.M), ".ci/run must run the README's test command"


@pytest.mark.slow  # 37 s on a loaded 2-core machine: the insertion GIF, the probe and image steps
def test_the_guide_runs_as_printed_after_the_readme(session):
    folder, _, _ = session
    blocks = _blocks(ROOT / "docs" / "guide.md")
    assert len(blocks) >= 5
    for block in blocks:
        r = _run(block, folder)
        assert r.returncode == 0, f"docs/guide.md block failed (exit {r.returncode}):\n{block}\n{r.stderr[-2000:]}"
    assert (folder / "insertion.gif").is_file() and (folder / "registration.json").is_file()


@pytest.mark.slow
def test_make_demo_runs_as_printed(tmp_path):
    # the Makefile in a new folder, with this checkout's .venv (its stamp newer than pyproject.toml)
    for name in ("Makefile", "pyproject.toml"):
        shutil.copy2(ROOT / name, tmp_path / name)
    venv = Path(sys.prefix)
    if not (venv / ".installed").is_file():
        pytest.skip("the tests run outside the Makefile's .venv")
    (tmp_path / ".venv").symlink_to(venv)
    demo_line = next(line for line in _make_block().splitlines() if line.startswith("make demo"))
    r = _run(demo_line.split("#")[0].strip(), tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (tmp_path / "trusbot-demo" / "report.html").is_file()
