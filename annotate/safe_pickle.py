"""A restricted unpickler for the pickles that demonstration datasets ship.

ClevrSkills stores its solver trace (`action_trace.pickle.bz2`) and action labels
(`action_labels.npy`) as pickles. Unpickling runs whatever callables the file names, so a
downloaded dataset could execute code. The solver code only ever puts builtins containers,
numbers, strings, tuples and numpy arrays / dtypes / scalars in them, so that is all this
unpickler admits; any other global is refused with an error naming the file and the global.
"""

from __future__ import annotations

import bz2
import io
import pickle
from pathlib import Path
from typing import Any

# (module, name) pairs a trace may reference. numpy 1.x pickles use numpy.core, numpy 2.x
# numpy._core; protocol-2 pickles of arrays encode their buffer through _codecs.encode.
_ALLOWED: frozenset[tuple[str, str]] = frozenset(
    [("builtins", n) for n in (
        "dict", "list", "tuple", "set", "frozenset", "int", "float", "complex", "str",
        "bytes", "bytearray", "bool", "slice", "range", "NoneType",
    )]
    + [(m, n) for m in ("numpy.core.multiarray", "numpy._core.multiarray")
       for n in ("_reconstruct", "scalar")]
    + [(m, "_frombuffer") for m in ("numpy.core.numeric", "numpy._core.numeric")]  # protocol 5 arrays
    + [("numpy", "ndarray"), ("numpy", "dtype"), ("_codecs", "encode")]
)
_ALLOWED_MODULE_PREFIXES = ("numpy.dtypes",)  # numpy >= 1.25 dtype classes (Float64DType, ...)


class ForbiddenPickleError(pickle.UnpicklingError):
    """The pickle names a global outside the allowed set; nothing of it was executed."""

    def __init__(self, path: str, module: str, name: str) -> None:
        self.path, self.module, self.name = path, module, name
        super().__init__(
            f"{path}: refused to unpickle forbidden global {module}.{name} "
            "(only builtins, tuples and numpy arrays/dtypes/scalars are allowed)"
        )


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, file: io.BufferedIOBase, path: str) -> None:
        super().__init__(file)
        self._path = path

    def find_class(self, module: str, name: str) -> Any:
        if module == "__builtin__":  # protocol <= 2 pickles name builtins the Python 2 way
            module = "builtins"
        if (module, name) in _ALLOWED or module.startswith(_ALLOWED_MODULE_PREFIXES):
            return super().find_class(module, name)
        raise ForbiddenPickleError(self._path, module, name)


def load_restricted(path: str | Path) -> Any:
    """Load a pickle (plain, or bz2-compressed when the name ends in .bz2) through the allow-list."""
    path = Path(path)
    opener = bz2.open if path.suffix == ".bz2" else open
    with opener(path, "rb") as fh:
        return _RestrictedUnpickler(fh, str(path)).load()


def loads_restricted(data: bytes, path: str = "<bytes>") -> Any:
    """Like load_restricted, for bytes already in memory; `path` names them in errors."""
    return _RestrictedUnpickler(io.BytesIO(data), path).load()
