"""The source registry: name -> where its Source and its command live. Adding a source is one
`Entry` line here plus its folder (see CONTRIBUTING.md).

Why lazy ("module:attribute" strings): `annotate --help` and `annotate validate` must not import
every source's readers (LIBERO's pulls h5py and the simulator's helpers); a source whose extra is
not installed fails only when used, with the pip command that installs it.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import typer

    from annotate.sources.base import Source


@dataclass(frozen=True)
class Entry:
    name: str     # the sub-command and the dataset's "source"
    source: str   # "module:SOURCE", a Source instance
    command: str  # "module:app", the source's Typer sub-app (`annotate <name>`)
    extra: str | None = None  # the pyproject extra its imports need, if any


REGISTRY: dict[str, Entry] = {e.name: e for e in (
    Entry("clevrskills", "annotate.sources.clevrskills.source:SOURCE", "annotate.sources.clevrskills.command:app"),
    Entry("teleop", "annotate.sources.teleop.source:SOURCE", "annotate.sources.teleop.command:app"),
    Entry("libero", "annotate.sources.libero.source:SOURCE", "annotate.sources.libero.command:app", extra="libero"),
)}


class UnknownSource(KeyError):
    def __str__(self) -> str:
        return f"no source named {self.args[0]!r}; known: {', '.join(REGISTRY)}"


def _load(name: str, target: str) -> Any:
    entry = REGISTRY.get(name)
    if entry is None:
        raise UnknownSource(name)
    module, attr = getattr(entry, target).split(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except ImportError as exc:
        if entry.extra is None or (exc.name or "").startswith("annotate"):
            raise
        raise ImportError(f"the {name} source needs {exc.name or 'a package'} that is not installed: "
                          f'pip install "hyt-annotate[{entry.extra}]" ({exc})', name=exc.name) from exc


def get_source(name: str) -> Source:
    """The registered Source called `name` (UnknownSource when there is none)."""
    return _load(name, "source")


def load_command(name: str) -> typer.Typer:
    """The Typer sub-app of the source called `name`."""
    return _load(name, "command")
