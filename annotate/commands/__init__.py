"""The `annotate` sub-commands that are not a source's own (validate, view, report, hyt) and the
demo generators that sit beneath a source's command (`annotate clevrskills generate`); cli.py
assembles them with the registered sources' commands."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

# source name -> "module:function:EPILOG" of the generator mounted as `annotate <source> generate`
# (LIBERO's generate is declared in its own command module).
GENERATORS = {"clevrskills": "annotate.commands.clevrskills_generate:generate:EPILOG"}


def load_generator(name: str) -> tuple[Callable[..., Any], str]:
    module, fn, epilog = GENERATORS[name].split(":")
    mod = importlib.import_module(module)
    return getattr(mod, fn), getattr(mod, epilog)
