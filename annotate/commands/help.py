"""Epilogs that survive click's help formatter: examples stay pasteable at 80 columns.

Click rewraps every epilog paragraph to the terminal width, which turns an example command into
a sentence: its `# comment` lands mid-line and a `\\` continuation lands inside a line, so the
printed command no longer runs. `epilog()` takes the examples as plain command lines and marks
their block with click's no-rewrap marker (`\\b`), wrapping each command here, at word
boundaries with shell continuations, so every line fits 80 columns and pastes as it reads.
"""

from __future__ import annotations

import textwrap

WIDTH = 76  # click indents an epilog by 2; a continuation backslash needs one more


def _wrap(command: str, indent: str = "  ", more: str = "      ") -> list[str]:
    lines: list[str] = []
    line = indent
    for word in command.split():
        if line.strip() and len(line) + 1 + len(word) + 2 > WIDTH:
            lines.append(line + " \\")
            line = more + word
        else:
            line = line + (" " if line.strip() else "") + word
    lines.append(line)
    return lines


def epilog(examples: list[str], *notes: str) -> str:
    """The help epilog: `examples` (each "annotate ...  # what it does"), then prose paragraphs."""
    block = ["\b", "Examples:"]
    for example in examples:
        command, _, comment = example.partition("  # ")
        if comment:
            block.extend(textwrap.wrap(comment.strip(), WIDTH, initial_indent="  # ", subsequent_indent="  # "))
        block.extend(_wrap(command.strip()))
    return "\n".join(block) + "".join(f"\n\n{n}" for n in notes)


def _plain_argument_usage() -> None:
    """Typer writes a required argument as `{path}` in the usage line, which reads like a shell
    brace or a template; click's own convention, the upper-case metavar (`DATASET`), is kept."""
    from typer.core import TyperArgument

    def usage_name(self) -> str:  # type: ignore[no-untyped-def]
        name = self.metavar or (self.name or "ARG").upper()
        name = name if self.required else f"[{name}]"
        return name + ("..." if self.nargs != 1 else "")

    if hasattr(TyperArgument, "_usage_display_name"):
        TyperArgument._usage_display_name = usage_name  # type: ignore[method-assign]


_plain_argument_usage()
