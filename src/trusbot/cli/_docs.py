"""The generated pages of docs/: ``cli.md`` from the argparse parser, ``layout.md`` from src/.

``python -m trusbot.cli._docs`` rewrites both (``make docs``); ``--check`` exits 1, naming the
stale file, when one differs from what the code gives (``tests/test_docs.py`` runs that, so
neither can go stale). The CLI reference leaves out hidden flags (``help=argparse.SUPPRESS``:
old names kept as aliases), as ``--help`` does; the layout lists every module of the package
by the first line of its docstring.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["reference_markdown", "layout_markdown", "main"]

_HEADER = """# trusbot command reference

Generated from the command line's own parser by `python -m trusbot.cli._docs` (`make docs`);
`tests/test_docs.py` fails when this file is stale. Every command also prints its part with
`trusbot COMMAND --help`.

{description}

Every command also takes `--config GEOMETRY.toml` (the robot's geometry; before or after the
command), `--robot-id NAME` and `--allow-other-robot` (see [file formats](formats.md)).
"""

_COMMON_FLAGS = {"--config", "--robot-id", "--allow-other-robot", "-h"}


def _cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def _flag(action: argparse.Action) -> str:
    if not action.option_strings:
        return f"`{action.metavar or action.dest}`"
    names = ", ".join(action.option_strings)
    if action.nargs == 0:
        return f"`{names}`"
    metavar = action.metavar
    if metavar is None and action.choices is not None:
        metavar = "{" + ",".join(map(str, action.choices)) + "}"
    metavar = metavar or action.dest.upper()
    shown = " ".join(metavar) if isinstance(metavar, tuple) else (
        " ".join([metavar] * action.nargs) if isinstance(action.nargs, int) else metavar)
    if action.nargs in ("*", "+"):
        shown = f"{shown} ..."
    return f"`{names} {shown}`"


def _meaning(action: argparse.Action) -> str:
    text = _cell(action.help or "")
    if action.choices is not None and action.metavar is not None:
        text += f" (one of {', '.join(f'`{c}`' for c in action.choices)})"
    if action.required and action.option_strings:
        text += " (required)"
    return text


def _section(parser: argparse.ArgumentParser, name: str, level: int, out: list[str]) -> None:
    groups = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    out.append(f"{'#' * level} `{name}`\n")
    if parser.description:
        out.append(_cell(parser.description) + "\n")
    rows = [a for a in parser._actions
            if a.help != argparse.SUPPRESS and not isinstance(a, argparse._SubParsersAction)
            and not set(a.option_strings) & _COMMON_FLAGS]
    if rows:
        out.append("| argument | meaning |\n|---|---|")
        out.extend(f"| {_flag(a)} | {_meaning(a)} |" for a in rows)
        out.append("")
    for group in groups:
        for sub, subparser in group.choices.items():
            _section(subparser, f"{name} {sub}", min(level + 1, 3), out)


def reference_markdown() -> str:
    """The text of docs/cli.md, from :func:`trusbot.cli._parser`."""
    from . import _parser
    parser = _parser()
    out = [_HEADER.format(description=_cell(parser.description or ""))]
    [commands] = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    out.append("Commands: " + ", ".join(f"[`{c}`](#trusbot-{c})" for c in commands.choices) + ".\n")
    for name, sub in commands.choices.items():
        _section(sub, f"trusbot {name}", 2, out)
    return "\n".join(out).rstrip() + "\n"


_LAYOUT_HEADER = """# Layout

Generated from the package by `python -m trusbot.cli._docs` (`make docs`): every module of
`src/trusbot` with the first line of its docstring; `tests/test_docs.py` fails when a module is
missing here.

Layers, from the bottom; a module imports only from its own layer or lower ones
(`tests/test_layers.py` reads every import and fails on an upward one):

1. `errors`, `paper`, `_lazy`, `randomness`, `progress`
2. `params`, `tolerances`, `tissue_ranges`, `drivers/robot_driver.py` (the interface every robot implements)
3. `kinematics/`, `io/`
4. `planning`, `planning_batch`, `workspace`, `safety`, `protocols`, `viz/`
5. `insertion`, `protocol_run`, `closed_loop`, `tip_filter`, `calibration/`, `uncertainty`, `igtl/`,
   `drivers/`, `trackers/`
6. `twin/` (a driver: the simulated robot and tracker)
7. `sim/` (the twin behind ADS and OpenIGTLink), `report/`
8. `collect`, `cli/`

A new command is a module in `cli/` with a `register(commands)` function (found without editing
`cli/__init__.py`; modules starting with `_` are helpers); see `cli/_common.py`. `tests/` mirrors
the package; `bench/` holds the benchmarks and their `RESULTS.md`.
"""


def _first_line(path: Path) -> str:
    import ast
    doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
    para = doc.split("\n\n")[0]
    return _cell(para) or "(no docstring)"


def layout_markdown(root: Path | None = None) -> str:
    """The text of docs/layout.md: the modules under ``root`` (the trusbot package)."""
    root = root or Path(__file__).parents[1]
    out = [_LAYOUT_HEADER]
    folders = sorted({p.parent for p in root.rglob("*.py") if "__pycache__" not in p.parts},
                     key=lambda d: (d != root, str(d)))
    for folder in folders:
        rel = folder.relative_to(root.parent).as_posix()
        out.append(f"## `src/{rel}/`\n")
        out.append(f"{_first_line(folder / '__init__.py')}\n" if (folder / "__init__.py").is_file() else "")
        out.append("| module | what it holds |\n|---|---|")
        for path in sorted(folder.glob("*.py")):
            if path.name == "__init__.py":
                continue
            out.append(f"| `{path.name}` | {_first_line(path)} |")
        out.append("")
    return "\n".join(line for line in out).rstrip() + "\n"


#: The generated pages, by their name in docs/.
PAGES = {"cli.md": reference_markdown, "layout.md": layout_markdown}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m trusbot.cli._docs",
                                description="write docs/cli.md and docs/layout.md from the code "
                                "(--check: compare only)")
    p.add_argument("--docs", default=str(Path(__file__).parents[3] / "docs"), help="the docs folder")
    p.add_argument("--check", action="store_true", help="exit 1 if a page differs")
    args = p.parse_args(argv)
    stale = []
    for name, make in PAGES.items():
        path = Path(args.docs) / name
        text = make()
        if args.check:
            if not path.is_file() or path.read_text(encoding="utf-8") != text:
                stale.append(str(path))
            continue
        from ..io import write_text_atomic
        write_text_atomic(path, text)
        print(f"wrote {path}")
    if stale:
        print(f"stale: {', '.join(stale)}: run python -m trusbot.cli._docs (make docs)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
