"""A restricted unpickler for the pickles that demonstration datasets ship.

ClevrSkills stores its solver trace (`action_trace.pickle.bz2`) as a pickle, and researchers
download such datasets from strangers: unpickling runs whatever callables the file names, so this
module is the one place where a data file could run code. Four layers: the first two each
stop code execution alone, the last two bound memory and time:

1. Names. `find_class` answers from a table of exact (module, name) pairs resolved once, at
   import, from the real modules. Nothing is imported or looked up at load time, so a dotted name
   (`("numpy.dtypes", "__builtins__.get")`, which protocol 4 would resolve attribute by attribute)
   or a module prefix can never reach anything: a pair is in the table or it is refused.
2. Structure. Before the C unpickler runs, the opcode stream is walked once with a symbolic
   stack (`_prescan`): opcodes that call arbitrary classes (INST, OBJ, NEWOBJ, EXT*, PERSID,
   out-of-band buffers) are refused, a global may be called by REDUCE only if it is a callable
   on the table, and no global may be the target of BUILD / APPEND / SETITEM (which would set
   attributes on our own guard functions). Memo indices must be the sequential ones a real
   pickler writes (the C unpickler preallocates up to a PUT's index: a 10-byte file could ask
   for 32 GB).
3. Sizes. Every callable is a guard that charges what it will allocate (bytes(n), numpy's
   array and scalar constructors, copies of containers per element) to one budget for the whole
   file, `max_bytes`, before it runs; the caller sets `max_bytes` from what the episode can need.
   Object dtypes are refused (an object array's state is a list copied at every BUILD, and a
   memoised list can feed any number of them); numeric arrays reference their pickled bytes.
4. Shape of the result. Containers nested deeper than MAX_DEPTH, cycles, and shared references
   that unfold into a huge tree (a list holding the same list twice, sixty levels deep) are
   refused after loading, in one pass that measures each container once.

Everything a refusal raises is a `PickleRefused` naming the file; nothing of it was executed.
"""

from __future__ import annotations

import bz2
import gzip
import importlib
import io
import math
import pickle
import pickletools
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_MAX_BYTES = 256 << 20  # a whole pickle, decompressed, and any one array in it
MAX_DEPTH = 64  # nesting of containers in the loaded value; real traces reach 6


class PickleRefused(pickle.UnpicklingError):
    """The pickle asks for something outside the policy; nothing of it was executed."""

    def __init__(self, path: str, reason: str) -> None:
        self.path, self.reason = path, reason
        super().__init__(f"{path}: {reason}")


class ForbiddenPickleError(PickleRefused):
    """The pickle names a global outside the allowed set."""

    def __init__(self, path: str, module: str, name: str) -> None:
        self.module, self.name = module, name
        super().__init__(
            path,
            f"refused to unpickle forbidden global {module}.{name} "
            "(only builtins containers, numbers, strings and numpy arrays/dtypes/scalars are allowed)",
        )


# --------------------------------------------------------------------------- the table


def _numpy_core(sub: str) -> Any:
    """numpy 2 keeps its internals in numpy._core, numpy 1 in numpy.core; never import the
    deprecated numpy.core shim on numpy 2 (it warns), and accept both names in files."""
    try:
        return importlib.import_module(f"numpy._core.{sub}")
    except ImportError:  # numpy < 1.26
        return importlib.import_module(f"numpy.core.{sub}")


_multiarray = _numpy_core("multiarray")
_numeric = _numpy_core("numeric")
_DTYPE_CLASSES = (
    "BoolDType", "Int8DType", "ByteDType", "UInt8DType", "UByteDType", "Int16DType", "ShortDType",
    "UInt16DType", "UShortDType", "Int32DType", "IntDType", "UInt32DType", "UIntDType", "Int64DType",
    "LongDType", "UInt64DType", "ULongDType", "LongLongDType", "ULongLongDType", "Float16DType",
    "Float32DType", "Float64DType", "LongDoubleDType", "Complex64DType", "Complex128DType",
    "CLongDoubleDType", "ObjectDType", "BytesDType", "StrDType", "VoidDType", "DateTime64DType",
    "TimeDelta64DType",
)


def _bytes_of(count: int, itemsize: int) -> int:
    return count * max(itemsize, 1)  # itemsize 0 ('S0', 'V0') still costs per element when used


class _Guards:
    """The allocating callables, each checking its size against the load's budget first."""

    def __init__(self, path: str, max_bytes: int) -> None:
        self.path, self.max_bytes, self.spent = path, max_bytes, 0

    def _check(self, nbytes: int, what: str) -> None:
        """Charge `nbytes` to the load: the budget is for all calls together, since a memoised
        argument can be passed to any number of them."""
        self.spent += nbytes
        if nbytes > self.max_bytes or self.spent > self.max_bytes:
            raise PickleRefused(self.path, f"{what} would allocate {nbytes:,} bytes ({self.spent:,} in all), over "
                                           f"the limit of {self.max_bytes:,} for this file")

    def _charge_args(self, fn: Any, args: tuple[Any, ...]) -> None:
        cost = 64
        for a in args:
            if isinstance(a, np.ndarray):
                cost += a.size * 64  # iterating an array makes one scalar object per element
            elif isinstance(a, (str, bytes, bytearray, list, tuple, set, frozenset, dict)):
                cost += len(a) * (1 if isinstance(a, (str, bytes, bytearray)) else 64)
            elif isinstance(a, int) and not isinstance(a, bool) and fn in (bytes, bytearray):
                cost += max(a, 0)
        self._check(cost, f"{fn.__name__}(...)")

    def _plain(self, fn: Any) -> Callable[..., Any]:
        def call(*args: Any) -> Any:
            self._charge_args(fn, args)
            return fn(*args)

        call.__name__ = f"{fn.__name__}_"
        return call

    def _count(self, shape: Any, what: str) -> int:
        dims = (shape,) if isinstance(shape, int) else tuple(shape)
        if not all(isinstance(d, (int, np.integer)) and not isinstance(d, bool) and d >= 0 for d in dims):
            raise PickleRefused(self.path, f"{what} has an invalid shape {shape!r}")
        if len(dims) > 32:
            raise PickleRefused(self.path, f"{what} has {len(dims)} dimensions")
        return math.prod(int(d) for d in dims)

    def _dtype(self, dtype: Any, what: str, array: bool = False) -> np.dtype:
        if not isinstance(dtype, np.dtype):
            raise PickleRefused(self.path, f"{what} needs a numpy dtype, found {type(dtype).__name__}")
        if array and dtype.hasobject:
            # An object array's state is a list copied pointer by pointer at every BUILD, and a
            # memoised list can be reused by any number of them; traces hold numeric arrays only.
            raise PickleRefused(self.path, f"{what}: arrays of Python objects ({dtype}) are not allowed in a trace")
        self._check(dtype.itemsize, f"{what} dtype {dtype}")
        return dtype

    def bytes_(self, *args: Any) -> bytes:
        if args and isinstance(args[0], int):
            self._check(args[0], "bytes(n)")
        else:
            self._charge_args(bytes, args)
        return bytes(*args)

    def bytearray_(self, *args: Any) -> bytearray:
        if args and isinstance(args[0], int):
            self._check(args[0], "bytearray(n)")
        else:
            self._charge_args(bytearray, args)
        return bytearray(*args)

    # Constructors that copy their argument (set(list), tuple(array), ...), charged per element.
    def set_(self, *a: Any) -> Any: return self._plain(set)(*a)  # noqa: E704
    def frozenset_(self, *a: Any) -> Any: return self._plain(frozenset)(*a)  # noqa: E704
    def list_(self, *a: Any) -> Any: return self._plain(list)(*a)  # noqa: E704
    def tuple_(self, *a: Any) -> Any: return self._plain(tuple)(*a)  # noqa: E704
    def dict_(self, *a: Any) -> Any: return self._plain(dict)(*a)  # noqa: E704
    def str_(self, *a: Any) -> Any: return self._plain(str)(*a)  # noqa: E704
    def int_(self, *a: Any) -> Any: return self._plain(int)(*a)  # noqa: E704
    def float_(self, *a: Any) -> Any: return self._plain(float)(*a)  # noqa: E704
    def complex_(self, *a: Any) -> Any: return self._plain(complex)(*a)  # noqa: E704
    def bool_(self, *a: Any) -> Any: return self._plain(bool)(*a)  # noqa: E704

    def encode(self, obj: Any, encoding: str = "utf-8", errors: str = "strict") -> bytes:
        # Protocol-2 numpy pickles carry array buffers as latin-1 text; no other codec is needed.
        if not isinstance(obj, str) or encoding not in ("latin1", "latin-1"):
            raise PickleRefused(self.path, f"_codecs.encode is allowed only for str to latin1, got {encoding!r}")
        return obj.encode("latin1", errors if errors in ("strict",) else "strict")

    def reconstruct(self, subtype: Any, shape: Any, dtype: Any) -> np.ndarray:
        if subtype is not np.ndarray:
            raise PickleRefused(self.path, f"_reconstruct of {getattr(subtype, '__name__', subtype)!r} (only numpy.ndarray)")
        dtype = np.dtype(dtype) if isinstance(dtype, (bytes, str)) and len(dtype) <= 8 else dtype
        dtype = self._dtype(dtype, "_reconstruct", array=True)
        self._check(_bytes_of(self._count(shape, "_reconstruct"), dtype.itemsize), "an array")
        return _multiarray._reconstruct(subtype, shape, dtype)

    def scalar(self, dtype: Any, *args: Any) -> Any:
        self._dtype(dtype, "scalar")
        return _multiarray.scalar(dtype, *args)

    def frombuffer(self, buf: Any, dtype: Any, shape: Any, order: Any) -> np.ndarray:
        dtype = self._dtype(dtype, "_frombuffer", array=True)
        self._check(_bytes_of(self._count(shape, "_frombuffer"), dtype.itemsize), "an array")
        return _numeric._frombuffer(buf, dtype, shape, order)

    def dtype(self, obj: Any, align: bool = False, copy: bool = False) -> np.dtype:
        if not isinstance(obj, str) or len(obj) > 16:  # numpy pickles dtypes by their short code ('f8', 'O8', 'V12', 'U5')
            raise PickleRefused(self.path, f"numpy.dtype({obj!r}) (dtypes are pickled by their short type code)")
        out = np.dtype(obj, align=bool(align), copy=bool(copy))
        # numpy pickles an object array's dtype as dtype('O8'); refusing it here refuses the array
        # (and any structured dtype with an object field, whose fields are built the same way).
        return self._dtype(out, "numpy.dtype", array=True)


# Values a pickle may name and REDUCE may call, by exact pair; the guard's method name, or the object.
_CALLABLE: dict[tuple[str, str], str | Any] = {
    **{("builtins", n): f"{n}_" for n in ("set", "frozenset", "complex", "list", "tuple", "dict", "int", "float",
                                          "str", "bool", "bytes", "bytearray")},
    ("_codecs", "encode"): "encode", ("numpy", "dtype"): "dtype",
    **{(f"numpy.{core}.multiarray", "_reconstruct"): "reconstruct" for core in ("core", "_core")},
    **{(f"numpy.{core}.multiarray", "scalar"): "scalar" for core in ("core", "_core")},
    **{(f"numpy.{core}.numeric", "_frombuffer"): "frombuffer" for core in ("core", "_core")},
}
# Values a pickle may name but never call: numpy.ndarray is _reconstruct's first argument, the
# dtype classes (numpy >= 1.25) appear when a dtype's class itself was pickled.
_VALUE_ONLY: dict[tuple[str, str], Any] = {
    ("numpy", "ndarray"): np.ndarray,
    **{("numpy.dtypes", n): getattr(np.dtypes, n) for n in _DTYPE_CLASSES if hasattr(getattr(np, "dtypes", None), n)},
}
ALLOWED_NAMES: frozenset[tuple[str, str]] = frozenset(_CALLABLE) | frozenset(_VALUE_ONLY)
_PY2_MODULES = {"__builtin__": "builtins"}  # protocol <= 2 pickles name builtins the Python 2 way


# --------------------------------------------------------------------------- the structural pre-scan

_FORBIDDEN_OPS = frozenset(
    ["INST", "OBJ", "NEWOBJ", "NEWOBJ_EX", "EXT1", "EXT2", "EXT4", "PERSID", "BINPERSID", "NEXT_BUFFER", "READONLY_BUFFER"]
)
_MUTATES_TOP = {"BUILD": 2, "APPEND": 2, "SETITEM": 3}  # opcode -> depth of the object it changes
_MUTATES_MARKED = frozenset(["APPENDS", "SETITEMS", "ADDITEMS"])  # the object below the mark
_MARK = object()
_STRINGS = frozenset(["SHORT_BINUNICODE", "BINUNICODE", "BINUNICODE8", "UNICODE", "STRING", "BINSTRING", "SHORT_BINSTRING"])
# opcode -> (pops to a MARK, other values popped, values pushed), from pickletools' table
_EFFECT = {
    op.name: (pickletools.markobject in op.stack_before,
              sum(1 for b in op.stack_before if b is not pickletools.markobject and b is not pickletools.stackslice),
              len(op.stack_after))
    for op in pickletools.opcodes
}


def _prescan(data: bytes, path: str) -> None:
    """Refuse a pickle whose opcode stream could call or mutate what it must not (see module doc)."""
    stack: list[Any] = []
    marks: list[int] = []
    memo: dict[int, Any] = {}

    def pop(n: int) -> list[Any]:
        if n > len(stack) - (marks[-1] if marks else 0) or n < 0:
            raise PickleRefused(path, "malformed pickle (stack underflow)")
        out = stack[len(stack) - n:]
        del stack[len(stack) - n:]
        return out

    def pop_mark() -> list[Any]:
        if not marks:
            raise PickleRefused(path, "malformed pickle (no MARK)")
        start = marks.pop()
        out = stack[start:]
        del stack[start:]
        return out

    def is_global(v: Any) -> bool:
        return isinstance(v, tuple) and len(v) == 3 and v[0] is _MARK

    try:
        ops = pickletools.genops(data)
        for op, arg, _pos in ops:
            name = op.name
            if name in _FORBIDDEN_OPS:
                raise PickleRefused(path, f"refused opcode {name} (it can instantiate arbitrary classes)")
            if name == "MARK":
                marks.append(len(stack))
                continue
            if name in ("GLOBAL", "STACK_GLOBAL"):
                module, qual = arg.split(" ", 1) if name == "GLOBAL" else pop(2)
                if not (isinstance(module, str) and isinstance(qual, str)):
                    raise PickleRefused(path, "refused STACK_GLOBAL whose names are not literal strings")
                if (_PY2_MODULES.get(module, module), qual) not in ALLOWED_NAMES:
                    raise ForbiddenPickleError(path, module, qual)
                stack.append((_MARK, module, qual))
                continue
            if name in ("PUT", "BINPUT", "LONG_BINPUT", "MEMOIZE"):
                index = len(memo) if name == "MEMOIZE" else int(arg)
                if index > len(memo):
                    raise PickleRefused(path, f"memo index {index} out of sequence (a real pickler writes {len(memo)})")
                if not stack:
                    raise PickleRefused(path, "malformed pickle (memo of an empty stack)")
                memo[index] = stack[-1]
                continue
            if name in ("GET", "BINGET", "LONG_BINGET"):
                if int(arg) not in memo:
                    raise PickleRefused(path, f"memo index {arg} was never stored")
                stack.append(memo[int(arg)])
                continue
            if name == "REDUCE":
                func, _args = pop(2)
                if is_global(func):
                    key = (_PY2_MODULES.get(func[1], func[1]), func[2])
                    if key not in _CALLABLE:
                        raise PickleRefused(path, f"refused to call {func[1]}.{func[2]} (it may be named, never called)")
                else:
                    raise PickleRefused(path, "refused REDUCE on a value that is not a named global")
                stack.append(None)
                continue
            if name in _MUTATES_TOP:
                depth = _MUTATES_TOP[name]
                if len(stack) < depth or is_global(stack[-depth]):
                    raise PickleRefused(path, f"refused {name} on a global (it would change our own objects)")
                pop(depth - 1)
                continue
            if name in _MUTATES_MARKED:
                items = pop_mark()
                if not stack or is_global(stack[-1]):
                    raise PickleRefused(path, f"refused {name} on a global (it would change our own objects)")
                del items
                continue
            # Every other opcode: pop what it takes, push one opaque value per result.
            uses_mark, takes, gives = _EFFECT[name]
            if uses_mark:
                pop_mark()
            if takes:
                pop(takes)
            if gives:
                stack.extend([arg if name in _STRINGS else None] * gives)
    except PickleRefused:
        raise
    except (ValueError, IndexError, KeyError, TypeError, UnicodeDecodeError) as exc:
        raise PickleRefused(path, f"malformed or truncated pickle ({exc})") from None


# --------------------------------------------------------------------------- loading


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, file: io.BufferedIOBase, path: str, guards: _Guards) -> None:
        super().__init__(file)
        self._path = path
        self._guards = guards

    def find_class(self, module: str, name: str) -> Any:
        key = (_PY2_MODULES.get(module, module), name)
        if key in _CALLABLE:
            entry = _CALLABLE[key]
            return getattr(self._guards, entry) if isinstance(entry, str) else entry
        if key in _VALUE_ONLY:
            return _VALUE_ONLY[key]
        raise ForbiddenPickleError(self._path, module, name)

    def persistent_load(self, pid: Any) -> Any:
        raise PickleRefused(self._path, "refused persistent id")


_CONTAINERS = (dict, list, tuple, set, frozenset)
MAX_NODES_PER_BYTE = 4  # the unfolded tree a pickle may describe, per byte of budget


def _check_shape(value: Any, path: str, max_bytes: int) -> None:  # noqa: C901
    """Refuse values that are cheap to load but ruin whoever walks them: containers nested deeper
    than MAX_DEPTH (RecursionError later), or shared references that unfold into a huge tree (a
    list holding the same list twice, sixty times over, is 2**60 elements to repr, compare or
    copy). One pass, each container measured once: its depth and its unfolded size."""
    if not isinstance(value, _CONTAINERS):
        return
    limit = max_bytes * MAX_NODES_PER_BYTE
    measured: dict[int, tuple[int, int]] = {}  # id -> (depth, unfolded nodes)
    keep: list[Any] = []  # holds measured objects alive so their ids stay unique

    stack: list[tuple[Any, bool]] = [(value, False)]
    while stack:
        v, expanded = stack.pop()
        if not expanded and id(v) in measured:
            continue
        items = [*v.keys(), *v.values()] if isinstance(v, dict) else v
        kids = [k for k in items if isinstance(k, _CONTAINERS)]
        if not expanded:
            measured[id(v)] = (-1, 0)  # in progress
            keep.append(v)
            stack.append((v, True))
            stack.extend((k, False) for k in kids)
            continue
        depth, nodes = 1, 1 + len(items)
        for k in kids:
            d, n = measured[id(k)]
            if d < 0:
                raise PickleRefused(path, "a container that contains itself (a cycle)")
            depth, nodes = max(depth, d + 1), nodes + n
        if depth > MAX_DEPTH:
            raise PickleRefused(path, f"containers nested deeper than {MAX_DEPTH} levels")
        if nodes > limit:
            raise PickleRefused(path, f"shared references unfold into more than {limit:,} elements")
        measured[id(v)] = (depth, nodes)


def read_capped(path: str | Path, max_bytes: int) -> bytes:
    """The file's bytes, decompressed when it ends in .bz2 or .gz, refused past `max_bytes`.

    Decompression is incremental, so a 1.5 KB bomb that would unpack to 2 GiB costs at most
    `max_bytes` of memory before it is refused."""
    path = Path(path)
    opener: Callable[..., Any] = {".bz2": bz2.open, ".gz": gzip.open}.get(path.suffix, open)
    try:
        with opener(path, "rb") as fh:
            data = fh.read(max_bytes + 1)
    except (OSError, EOFError, ValueError) as exc:
        raise PickleRefused(str(path), f"unreadable or corrupt compressed file ({type(exc).__name__}: {exc})") from None
    if len(data) > max_bytes:
        raise PickleRefused(str(path), f"decompresses to more than {max_bytes:,} bytes, the most this episode can need")
    return data


def loads_restricted(data: bytes, path: str = "<bytes>", max_bytes: int = DEFAULT_MAX_BYTES) -> Any:
    """Unpickle `data` through the policy; `path` names it in errors."""
    if len(data) > max_bytes:
        raise PickleRefused(path, f"{len(data):,} bytes of pickle, over the limit of {max_bytes:,}")
    _prescan(data, path)
    value = _RestrictedUnpickler(io.BytesIO(data), path, _Guards(path, max_bytes)).load()
    _check_shape(value, path, max_bytes)
    return value


def load_restricted(path: str | Path, max_bytes: int = DEFAULT_MAX_BYTES) -> Any:
    """Load a pickle file (plain, .bz2 or .gz) through the policy, at most `max_bytes` decompressed."""
    return loads_restricted(read_capped(path, max_bytes), str(path), max_bytes)
