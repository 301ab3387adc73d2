"""What every `annotate` sub-command shares: the console, usage errors, defaults."""

from __future__ import annotations

import os
from enum import Enum

import typer
from rich.console import Console

console = Console(stderr=True)


class Images(str, Enum):
    jpeg = "jpeg"
    none = "none"


def default_workers() -> int:
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, min(8, cpus))


def fail(message: str, code: int = 2) -> None:
    """Print a usage error (what is wrong and what to do) and exit with status 2."""
    console.print(f"[bold red]error:[/] {message}")
    raise typer.Exit(code)
