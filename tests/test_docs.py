"""docs/: the generated pages are current, the Python examples run, every link stays inside."""

import re
from pathlib import Path

import pytest

from trusbot.cli import _docs

ROOT = Path(__file__).parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def test_generated_pages_are_current():
    assert _docs.main(["--check", "--docs", str(ROOT / "docs")]) == 0, \
        "docs/cli.md or docs/layout.md is stale: run python -m trusbot.cli._docs (make docs)"


def test_the_check_fails_on_a_stale_page(tmp_path, capsys):
    for name, make in _docs.PAGES.items():
        (tmp_path / name).write_text(make())
    assert _docs.main(["--check", "--docs", str(tmp_path)]) == 0
    (tmp_path / "cli.md").write_text((tmp_path / "cli.md").read_text().replace("--target", "--goal"))
    assert _docs.main(["--check", "--docs", str(tmp_path)]) == 1
    assert "cli.md" in capsys.readouterr().err


def test_the_reference_has_every_command_and_flag_of_the_parser():
    from trusbot.cli import _parser
    text = _docs.reference_markdown()
    commands = next(a for a in _parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, sub in commands.choices.items():
        assert f"## `trusbot {name}`" in text
        for action in sub._actions:
            if action.help != "==SUPPRESS==" and action.option_strings and "-h" not in action.option_strings:
                assert action.option_strings[-1] in text, (name, action.option_strings)


def test_the_layout_names_every_module():
    text = _docs.layout_markdown()
    for path in (ROOT / "src" / "trusbot").rglob("*.py"):
        if path.name != "__init__.py":
            assert f"| `{path.name}` |" in text, path


def _links(page: Path):
    for m in re.finditer(r"\[[^\]]*\]\(([^)\s]+)\)", page.read_text(encoding="utf-8")):
        yield m.group(1)


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_links_stay_in_the_repository_and_resolve(page):
    text = page.read_text(encoding="utf-8")
    assert not re.search(r"https?://", text), f"{page.name} links outside the repository"
    for link in _links(page):
        target, _, anchor = link.partition("#")
        path = (page.parent / target).resolve() if target else page
        assert path.is_file(), f"{page.name}: {link} names no file"
        assert ROOT.resolve() in path.parents, f"{page.name}: {link} is outside the repository"
        if anchor:
            headings = [re.sub(r"[^\w\- ]", "", h).strip().lower().replace(" ", "-")
                        for h in re.findall(r"^#+ (.*)$", path.read_text(encoding="utf-8"), re.M)]
            assert anchor in headings, f"{page.name}: no heading for #{anchor} in {path.name}"


def test_the_readme_links_every_page_of_docs():
    linked = {(ROOT / link.partition("#")[0]).resolve() for link in _links(ROOT / "README.md")}
    for page in (ROOT / "docs").glob("*.md"):
        assert page.resolve() in linked, f"README does not link docs/{page.name}"


def test_the_python_pages_examples_run(tmp_path, monkeypatch, capsys):
    text = (ROOT / "docs" / "python.md").read_text(encoding="utf-8")
    blocks = re.findall(r"^```python\n(.*?)^```", text, re.M | re.S)
    assert len(blocks) >= 3
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for block in blocks:
        exec(compile(block, "docs/python.md", "exec"), namespace)
    out = capsys.readouterr().out
    assert "robot trus-1" in out and "dd1 " in out


def _command_lines(page: Path):
    """The ``trusbot ...`` lines of a page's code blocks (not run: they need a robot or a server)."""
    text = page.read_text(encoding="utf-8")
    for block in re.findall(r"^```[a-z]*\n(.*?)^```", text, re.M | re.S):
        for line in block.splitlines():
            line = line.split("  #")[0].strip().removeprefix("$ ")
            if line.startswith("trusbot "):
                yield line


@pytest.mark.parametrize("name", ["hardware.md", "slicer.md"])
def test_the_pages_commands_that_need_hardware_parse(name):
    # what cannot run here (a robot, a tracker, a server that runs until stopped) is at least a
    # command line the parser takes: no misspelt flag, no missing argument
    import shlex

    from trusbot.cli import _parser
    env = {"$ROBOT": "ads://127.0.0.1.1.1:851@127.0.0.1:48898", "$TRACKER": "igtl://127.0.0.1:18945"}
    lines = list(_command_lines(ROOT / "docs" / name))
    assert lines, f"docs/{name} has no trusbot command"
    for line in lines:
        for var, value in env.items():
            line = line.replace(var, value)
        try:
            _parser().parse_args(shlex.split(line)[1:])
        except SystemExit as exc:
            pytest.fail(f"docs/{name}: `{line}` is refused by the parser (exit {exc.code})")
