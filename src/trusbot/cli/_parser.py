"""The argument parser of every ``trusbot`` command: argparse with the manners a user needs.

- A mistyped flag or command is answered by the command it was typed to, with its own
  usage line and a "did you mean" (:mod:`difflib`; Python 3.11's argparse has no
  ``suggest_on_error``), never by the top-level usage.
- Choices are case-insensitive: ``--method MAP`` is ``--method map``.
- No abbreviated flags (``--fig``): a prefix is answered with the whole name.
- A hidden alias (:func:`hidden_alias`) keeps an old flag name working for scripts and
  old READMEs without showing it in ``--help``; giving both names is refused.
"""

from __future__ import annotations

import argparse
import difflib
from typing import Any, Sequence

__all__ = ["TrusbotParser", "hidden_alias", "suggestion"]


def suggestion(word: str, candidates: Sequence[str]) -> str:
    """``"; did you mean 'X'?"`` for the closest of ``candidates`` to ``word``, or ``""``.

    >>> suggestion("--figur", ["--figure", "--json"])
    "; did you mean '--figure'?"
    """
    close = difflib.get_close_matches(word, list(candidates), n=1, cutoff=0.6)
    if not close:  # a case slip is close whatever its length
        close = [c for c in candidates if c.casefold() == word.casefold()][:1]
    return f"; did you mean '{close[0]}'?" if close else ""


class TrusbotParser(argparse.ArgumentParser):
    """:class:`argparse.ArgumentParser` with suggestions, its own usage on its errors,
    case-insensitive choices and hidden aliases (module docstring). Sub-parsers made by
    :meth:`add_subparsers` are of this class too. A flag is given whole: argparse's
    abbreviations (``--fig`` for ``--figure``) are off, since a new flag can silently change
    what an abbreviation in a script means; a prefix gets a suggestion instead."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def parse_known_args(self, args: Sequence[str] | None = None,  # type: ignore[override]
                         namespace: argparse.Namespace | None = None):
        parsed, extras = super().parse_known_args(args, namespace)
        if extras:  # this parser reports them, with its usage, rather than the top level's
            self.error(self._unrecognized(extras))
        self._merge_aliases(parsed)
        return parsed, extras

    def _unrecognized(self, extras: list[str]) -> str:
        visible = [s for a in self._actions if a.help is not argparse.SUPPRESS
                   for s in a.option_strings]
        first = next((e for e in extras if e.startswith("-")), None)
        hint = suggestion(first.split("=", 1)[0], visible) if first else ""
        return f"unrecognized arguments: {' '.join(extras)}{hint}"

    def _merge_aliases(self, namespace: argparse.Namespace) -> None:
        for action in self._actions:
            main = getattr(action, "alias_of", None)
            if main is None or not hasattr(namespace, action.dest):
                continue
            value = getattr(namespace, action.dest)
            delattr(namespace, action.dest)
            if value is None:
                continue
            if getattr(namespace, main.dest, None) is not None:
                self.error(f"{_name(main)} and {action.option_strings[0]} are two names of one "
                           "argument: give one of them")
            setattr(namespace, main.dest, value)
        for action in self._actions:
            if getattr(action, "required_with_alias", False) and getattr(namespace, action.dest) is None:
                self.error(f"the following arguments are required: {_name(action)}")

    def _get_value(self, action: argparse.Action, arg_string: str) -> Any:
        if (action.choices is not None and not isinstance(action, argparse._SubParsersAction)
                and isinstance(arg_string, str) and arg_string not in action.choices):
            folded = [c for c in action.choices if isinstance(c, str)
                      and c.casefold() == arg_string.casefold()]
            if len(folded) == 1:
                arg_string = folded[0]
        return super()._get_value(action, arg_string)

    def _check_value(self, action: argparse.Action, value: Any) -> None:
        if action.choices is not None and value not in action.choices:
            choices = [str(c) for c in action.choices]
            raise argparse.ArgumentError(
                action, f"invalid choice: {value!r}{suggestion(str(value), choices)} "
                f"(choose from {', '.join(map(repr, choices))})")


def _name(action: argparse.Action) -> str:
    return action.option_strings[0] if action.option_strings else str(action.metavar or action.dest)


def hidden_alias(parser: argparse.ArgumentParser, flag: str, of: argparse.Action,
                 **kwargs: Any) -> argparse.Action:
    """Accept ``flag`` as an old, hidden name of the argument ``of`` (not shown in ``--help``).

    ``of`` may be a positional: it is then made optional on the command line
    (``nargs="?"``) and still required, given by its place or by ``flag``; a required
    flag stays required, given by either name.
    ``kwargs`` go to :meth:`~argparse.ArgumentParser.add_argument` (``type``, ``nargs``).
    """
    alias = parser.add_argument(flag, dest=f"{of.dest}__alias_{flag.strip('-')}", default=None,
                                help=argparse.SUPPRESS, metavar=of.metavar, **kwargs)
    alias.alias_of = of  # type: ignore[attr-defined]
    if not of.option_strings and of.nargs is None:
        of.nargs = "?"
        of.required = False
        of.required_with_alias = True  # type: ignore[attr-defined]
    elif of.required:
        of.required = False
        of.required_with_alias = True  # type: ignore[attr-defined]
    for name in ("trusbot_file",):  # the alias is the same kind of file as its argument
        if hasattr(of, name):
            setattr(alias, name, getattr(of, name))
    return alias
