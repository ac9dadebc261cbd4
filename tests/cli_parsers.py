"""The sub-commands of the ``trusbot`` parser, for tests that check all of them."""

from __future__ import annotations

import argparse
from typing import Iterator


def leaf_parsers(parser: argparse.ArgumentParser,
                 path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    """(words of the command, its parser) for every command that runs (``calibrate stage``)."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
        return
    for name, child in subs[0].choices.items():
        yield from leaf_parsers(child, (*path, name))


def required_argv(parser: argparse.ArgumentParser, given: set[str], files: dict[str, str]) -> list[str]:
    """Words that satisfy the parser's required arguments whose dests are not in ``given``.

    A file argument gets ``files["out"]`` (an output or folder) or ``files["other"]`` (an
    input); a choice its first; a required group its first file argument.
    """
    from trusbot.cli._files import file_role
    argv: list[str] = []
    groups = [g for g in parser._mutually_exclusive_groups if g.required]
    in_group = {a.dest for g in groups for a in g._group_actions}
    for g in groups:
        if not any(a.dest in given for a in g._group_actions):
            pick = next((a for a in g._group_actions if file_role(a)), g._group_actions[0])
            argv += [pick.option_strings[0], files["other"]]
    for action in parser._actions:
        required = action.required or getattr(action, "required_with_alias", False)
        if not required or action.dest in given or action.dest in in_group:
            continue
        role = file_role(action)
        if role is not None:
            value = files["out"] if role.kind != "input" else files["other"]
        elif action.choices:
            value = sorted(action.choices)[0]
        else:
            raise AssertionError(f"no value for the required {action.dest}: teach required_argv one")
        argv += ([action.option_strings[0]] if action.option_strings else []) + [value]
    return argv
