"""`annotate validate DIR`: check a dataset and report every problem at once."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from annotate.commands.common import console


def validate(
    path: Annotated[Path, typer.Argument(metavar="DATASET", help="A dataset folder written by annotate.")],
) -> None:
    """Check a dataset against its schema and manifest; report every problem found at once.

    Exit 0: valid; 1: problems (listed, each naming its file; a dataset with no episodes is one);
    2: the path is not a folder."""
    from annotate.commands.common import fail
    from annotate.shards.validate import validate_dataset

    if not path.is_dir():  # nothing to check: a mistyped path, not an invalid dataset
        what = "does not exist" if not path.exists() and not path.is_symlink() else "is not a folder"
        fail(f"{path} {what}; pass the --out folder of an annotate run")
    problems = validate_dataset(path)
    if not problems:
        console.print(f"[green]valid[/]: {path}")
        raise typer.Exit(0)
    console.print(f"[bold red]{len(problems)} problem(s)[/] in {path}:")
    for p in problems:
        console.print(f"  - {p}")
    raise typer.Exit(1)
