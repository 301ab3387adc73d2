"""`annotate validate DIR`: check a dataset and report every problem at once."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from annotate.commands.common import console


def validate(
    path: Annotated[Path, typer.Argument(metavar="DATASET", help="A dataset folder written by annotate.")],
) -> None:
    """Check a dataset against its schema and manifest; report every problem found at once."""
    from annotate.shards.validate import validate_dataset

    problems = validate_dataset(path)
    if not problems:
        console.print(f"[green]valid[/]: {path}")
        raise typer.Exit(0)
    console.print(f"[bold red]{len(problems)} problem(s)[/] in {path}:")
    for p in problems:
        console.print(f"  - {p}")
    raise typer.Exit(1)
