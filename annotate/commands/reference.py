"""The README's option reference, made from the app itself so that it lists every option of
every command and cannot drift (tests/test_commands_help.py compares the two)."""

from __future__ import annotations

import re
from typing import Any

BEGIN, END = "<!-- options:begin -->", "<!-- options:end -->"


def _commands(cmd: Any, path: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], Any]]:
    found = [(path, cmd)]
    if hasattr(cmd, "list_commands"):
        ctx = cmd.context_class(cmd)
        for name in cmd.list_commands(ctx):
            found += _commands(cmd.get_command(ctx, name), path + (name,))
    return found


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _machine_free(name: str, meaning: str) -> str:
    """--workers defaults to this machine's CPUs (at most 8): say so, not this machine's count."""
    if name.startswith("--workers"):
        return re.sub(r"\[default: \d+\]", "[default: the CPUs available, at most 8]", meaning)
    return meaning


def options_reference() -> str:
    """Markdown: per command, its arguments and visible options, as its --help shows them."""
    import typer.main

    from cli import app

    out = [BEGIN]
    for path, cmd in _commands(typer.main.get_command(app)):
        ctx = cmd.context_class(cmd, info_name=" ".join(("annotate",) + path))
        records = [p.get_help_record(ctx) for p in cmd.params if p.name != "help" and not getattr(p, "hidden", False)]
        records = [r for r in records if r]
        if not records:
            continue
        out += ["", f"`{' '.join(('annotate',) + path)}`", "", "| option | meaning (default) |", "| --- | --- |"]
        out += [f"| `{_cell(name)}` | {_machine_free(name, _cell(meaning))} |" for name, meaning in records]
    out += ["", END]
    return "\n".join(out)


if __name__ == "__main__":
    print(options_reference())
