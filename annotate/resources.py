"""Where the bundled prompts, schemas and samples live.

The repository keeps `prompts/`, `schemas/` and `data_samples/` at its top level (they are
project artefacts people edit and read), while an installed wheel ships them inside the package
as `annotate/prompts`, `annotate/schemas` and `annotate/data_samples` (see pyproject.toml). One
lookup serves both: the installed copy when it is there, else the checkout's top level.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

_PACKAGE_DIR = Path(__file__).resolve().parent
_KINDS = ("prompts", "schemas", "data_samples")


@cache
def resource_dir(kind: str) -> Path:
    """Return the folder of bundled `prompts`, `schemas` or `data_samples`."""
    if kind not in _KINDS:
        raise ValueError(f"unknown resource kind {kind!r}; expected one of {_KINDS}")
    for candidate in (_PACKAGE_DIR / kind, _PACKAGE_DIR.parent / kind):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(
        f"hyt-annotate's bundled {kind}/ folder is missing (looked in {_PACKAGE_DIR / kind} and "
        f"{_PACKAGE_DIR.parent / kind}); reinstall the package with `pip install hyt-annotate`"
    )
