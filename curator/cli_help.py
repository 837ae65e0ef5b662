"""Help that shows flags as flags: typer (0.29) prints a type after every option, so ``--dry-run
<bool>`` reads as if it took a value. Commands and groups made with these classes print a flag bare
(``--dry-run``, ``--replay/--no-replay``); curator.cli and curator.viz.cli use them."""

from __future__ import annotations

from typing import Any

from typer.core import TyperCommand, TyperGroup


def bare_flags(params: list[Any]) -> list[Any]:
    """``params`` with each flag's type left out of the help (an empty metavar); other options keep theirs."""
    for p in params:
        if getattr(p, "is_flag", False) and p.metavar is None:
            p.metavar = ""
    return params


class FlagCommand(TyperCommand):
    """A typer command whose help prints flags without ``<bool>``."""

    def get_params(self, ctx: Any) -> list[Any]:
        return bare_flags(super().get_params(ctx))


class FlagGroup(TyperGroup):
    """A typer group (an app's own options: --quiet, --version, --help) whose help prints flags without ``<bool>``."""

    def get_params(self, ctx: Any) -> list[Any]:
        return bare_flags(super().get_params(ctx))
