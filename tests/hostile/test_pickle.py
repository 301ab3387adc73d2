"""The restricted unpickler against what an attacker would write (issue 11, part 1).

A fuzz test builds random opcode streams from the pickle opcode table and records every object
`find_class` hands out; the known escapes each get a hand-written payload.
"""

import bz2
import glob
import os
import pickle
import pickletools
import struct
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from annotate import safe_pickle
from annotate.safe_pickle import ALLOWED_NAMES, ForbiddenPickleError, PickleRefused, load_restricted, loads_restricted

MARKER = "/tmp/hyt-hostile-pickle-ran"


def _u(s: str) -> bytes:
    """SHORT_BINUNICODE / BINUNICODE of s."""
    b = s.encode()
    return (b"\x8c" + bytes([len(b)]) + b) if len(b) < 256 else (b"X" + struct.pack("<I", len(b)) + b)


def _stack_global(module: str, name: str) -> bytes:
    return _u(module) + _u(name) + b"\x93"


def _call(func: bytes, *args: bytes) -> bytes:
    return func + b"(" + b"".join(args) + b"tR"


P4 = b"\x80\x04"
CODE = f"open({MARKER!r}, 'w').write('x')"


@pytest.fixture(autouse=True)
def _no_marker():
    if os.path.exists(MARKER):
        os.remove(MARKER)
    yield
    assert not os.path.exists(MARKER), "a pickle ran code"


# --------------------------------------------------------------------------- known escapes


ALLOWED_MODULES = sorted({m for m, _ in ALLOWED_NAMES} | {"__builtin__"})
DOTTED = ["__builtins__.get", "__builtins__.__getitem__", "__class__.__base__", "__dict__.get", "sys.modules.get",
          "os.system", "_reconstruct.__self__", "dtype.__init__.__globals__.get", "ndarray.__reduce__", "__loader__.load_module"]


@pytest.mark.parametrize("module", ALLOWED_MODULES)
@pytest.mark.parametrize("dotted", DOTTED)
def test_dotted_names_never_resolve_through_an_allowed_module(module, dotted):
    # ("numpy.dtypes", "__builtins__.get")("exec")(code): the escape the issue reported.
    getter = _call(_stack_global(module, dotted), _u("exec"))
    payload = P4 + _call(getter, _u(CODE)) + b"."
    with pytest.raises(ForbiddenPickleError) as err:
        loads_restricted(payload, "action_trace.pickle.bz2")
    assert "action_trace.pickle.bz2" in str(err.value) and dotted in str(err.value)


@pytest.mark.parametrize("module,name", [("builtins", "eval"), ("builtins", "exec"), ("builtins", "getattr"),
                                         ("builtins", "__import__"), ("os", "system"), ("posix", "system"),
                                         ("subprocess", "Popen"), ("numpy", "load"), ("numpy", "memmap"),
                                         ("numpy.dtypes", "StringDType_"), ("numpy.testing", "_private"),
                                         ("copyreg", "_reconstructor"), ("numpy._core.multiarray", "fromfile")])
def test_names_outside_the_table_are_refused(module, name):
    for payload in (P4 + _call(_stack_global(module, name), _u("x")) + b".",
                    b"c" + module.encode() + b"\n" + name.encode() + b"\n(S'x'\ntR."):
        with pytest.raises(ForbiddenPickleError, match=f"{module}.{name}"):
            loads_restricted(payload, "x.pkl")


HUGE = 1 << 40


@pytest.mark.parametrize("payload,what", [
    (P4 + _call(_stack_global("builtins", "bytearray"), b"\x8a\x06" + HUGE.to_bytes(6, "little")) + b".", "bytearray(n)"),
    (P4 + _call(_stack_global("builtins", "bytes"), b"\x8a\x06" + HUGE.to_bytes(6, "little")) + b".", "bytes(n)"),
    (P4 + _call(_stack_global("numpy._core.multiarray", "_reconstruct"), _stack_global("numpy", "ndarray"),
                b"(\x8a\x06" + HUGE.to_bytes(6, "little") + b"t", b"C\x01b") + b".", "an array"),
    (P4 + _call(_stack_global("numpy.core.multiarray", "_reconstruct"), _stack_global("numpy", "ndarray"),
                b"(J\x00\x00\x01\x00J\x00\x00\x01\x00t", _call(_stack_global("numpy", "dtype"), _u("S0"))) + b".", "an array"),
    (P4 + _call(_stack_global("numpy", "dtype"), _u("V2000000000")) + b".", "dtype"),
])
def test_allocating_callables_check_sizes_before_they_run(payload, what):
    with pytest.raises(PickleRefused, match="over the limit") as err:
        loads_restricted(payload, "t.pkl", max_bytes=1 << 20)
    assert what in str(err.value)


def test_value_only_names_cannot_be_called():
    # numpy.ndarray((2**40,)) would allocate; ndarray may only be _reconstruct's argument.
    payload = P4 + _call(_stack_global("numpy", "ndarray"), b"(\x8a\x06" + HUGE.to_bytes(6, "little") + b"t") + b"."
    with pytest.raises(PickleRefused, match="never called"):
        loads_restricted(payload, "t.pkl")


def test_globals_cannot_be_mutated():
    # BUILD on our own guard would let a pickle rewrite its __defaults__ / __dict__.
    state = b"}" + _u("__defaults__") + b")s"
    for payload in (P4 + _stack_global("builtins", "bytes") + state + b"b.",
                    P4 + _stack_global("builtins", "list") + b"(" + _u("x") + b"e.",
                    P4 + _stack_global("builtins", "dict") + _u("k") + _u("v") + b"s."):
        with pytest.raises(PickleRefused, match="on a global"):
            loads_restricted(payload, "t.pkl")


@pytest.mark.parametrize("payload", [
    b"(cbuiltins\nlist\no.",                        # OBJ
    b"(ibuiltins\nlist\n.",                         # INST
    P4 + _stack_global("builtins", "list") + b")\x81.",  # NEWOBJ
    b"\x80\x02\x82\x01.",                           # EXT1
    b"\x80\x02Pabc\n.",                            # PERSID
    b"\x80\x05\x97.",                               # NEXT_BUFFER
])
def test_opcodes_that_instantiate_classes_are_refused(payload):
    with pytest.raises(PickleRefused, match="refused"):
        loads_restricted(payload, "t.pkl")


def test_memo_index_bomb_is_refused_before_the_unpickler_preallocates():
    # LONG_BINPUT 2**32-2: the C unpickler would grow its memo table to 2**33 pointers (64 GB).
    with pytest.raises(PickleRefused, match="memo index"):
        loads_restricted(b"\x80\x04Nr\xfe\xff\xff\xff0N.", "t.pkl")


def test_deep_nesting_is_refused_not_a_crash():
    depth = 200_000
    payload = b"\x80\x04" + b"]" * depth + b"a" * (depth - 1) + b"."
    with pytest.raises(PickleRefused, match="nested deeper"):
        loads_restricted(payload, "t.pkl")


def test_shared_references_that_unfold_exponentially_are_refused():
    # L0 = [None]; Li = [Li-1, Li-1]: 61 levels, 2**60 elements for repr, == or deepcopy.
    payload = b"\x80\x04](N" + b"e\x94"  # memo 0 = [None]
    for i in range(40):
        payload += b"](h" + bytes([i]) + b"h" + bytes([i]) + b"e\x94"
    with pytest.raises(PickleRefused, match="unfold into more than"):
        loads_restricted(payload + b".", "t.pkl", max_bytes=1 << 20)


def test_cycles_are_refused():
    with pytest.raises(PickleRefused, match="contains itself"):
        loads_restricted(b"\x80\x04]\x94h\x00a.", "t.pkl")


def test_the_allocation_budget_is_for_the_whole_file():
    # one 600 KB string, memoised, copied by bytearray() twenty times: each call is under the
    # limit, together they are far over it.
    big = b"B" + (600 << 10).to_bytes(4, "little") + bytes(600 << 10) + b"\x94"
    call = _stack_global("builtins", "bytearray") + b"\x94" + b"0"
    payload = P4 + big + call + b"(" + b"".join(b"h\x01(h\x00tR" for _ in range(20)) + b"l."
    with pytest.raises(PickleRefused, match="in all"):
        loads_restricted(payload, "t.pkl", max_bytes=4 << 20)


def test_object_arrays_are_refused():
    with pytest.raises(PickleRefused, match="arrays of Python objects"):
        loads_restricted(pickle.dumps(np.array(["a", None], dtype=object), protocol=4), "t.pkl")


def test_truncated_and_garbage_pickles_are_refused():
    good = pickle.dumps([{"a": np.arange(3)}], protocol=4)
    for bad in (good[: len(good) // 2], b"\xff\xfe", b"", b"\x80\x04\x95\xff\xff\xff\xff\xff\xff\xff\x7f"):
        with pytest.raises((PickleRefused, pickle.UnpicklingError, EOFError)):
            loads_restricted(bad, "t.pkl")


# --------------------------------------------------------------------------- what must still load


def _as_numpy1(data: bytes) -> bytes:
    """The same pickle as numpy 1.x writes it: numpy.core.* instead of numpy._core.* (no framing)."""
    out, ops = [], list(pickletools.genops(data))
    for i, (op, arg, pos) in enumerate(ops):
        end = ops[i + 1][2] if i + 1 < len(ops) else len(data)
        if op.name == "FRAME":
            continue
        if op.name in ("SHORT_BINUNICODE", "BINUNICODE") and "numpy._core" in arg:
            out.append(_u(arg.replace("numpy._core", "numpy.core")))
        elif op.name == "GLOBAL" and "numpy._core" in arg:
            out.append(b"c" + arg.replace("numpy._core", "numpy.core").replace(" ", "\n").encode() + b"\n")
        else:
            out.append(data[pos:end])
    return b"".join(out)


VALUES = [np.array([1.0, 2.0]), np.float32(1.5), np.int64(3), np.bool_(True), np.dtype("f4"),
          np.array([1], dtype=[("a", "<f4"), ("b", "i8", (2,))]),
          np.array([b"x"]), np.array(["xy"]), np.asfortranarray(np.arange(4.0).reshape(2, 2)), np.zeros((0, 3)),
          np.arange(10)[::2], np.datetime64("2020-01-01"), np.dtypes.Float64DType,
          {1, 2}, frozenset([1]), bytearray(b"ab"), b"x", 1 + 2j, (1, ("a", None)), [1, [2.5]], {"k": (True, -7)}]


@pytest.mark.parametrize("protocol", [0, 1, 2, 3, 4, 5])
@pytest.mark.parametrize("style", ["numpy2", "numpy1"])
def test_everything_a_trace_holds_loads_in_both_numpy_styles(protocol, style):
    for value in VALUES:
        data = pickle.dumps(value, protocol=protocol)
        if style == "numpy1":
            data = _as_numpy1(data)
            assert b"numpy._core" not in data
        back = loads_restricted(data, "t.pkl")
        assert type(back) is type(value)
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(back, value)
            assert back.dtype == value.dtype
        else:
            assert back == value


def test_real_clevrskills_traces_load_unchanged():
    paths = sorted(glob.glob("data_samples/clevrskills/*/traj_*/action_trace.pickle.bz2"))
    assert paths
    for path in paths:
        with bz2.open(path) as fh:
            data = fh.read()
        want = pickle.loads(data)
        got = load_restricted(path)
        assert pickle.dumps(got, protocol=4) == pickle.dumps(want, protocol=4)
        got1 = loads_restricted(_as_numpy1(data), path)
        assert pickle.dumps(got1, protocol=4) == pickle.dumps(want, protocol=4)


# --------------------------------------------------------------------------- fuzz

_ALLOWED_OBJECTS = {id(v) for v in safe_pickle._VALUE_ONLY.values()} | {
    id(v) for v in safe_pickle._CALLABLE.values() if not isinstance(v, str)}
_GUARD_METHODS = {v for v in safe_pickle._CALLABLE.values() if isinstance(v, str)}
_NAMES = sorted({n for pair in ALLOWED_NAMES for n in pair} | {"__builtin__", "os", "system", "eval", "exec",
                 "__builtins__.get", "getattr", "numpy.dtypes", "posix", "__import__", "__reduce_ex__"})
_BY_CODE = {op.code.encode("latin1"): op for op in pickletools.opcodes}


def _arg_bytes(op, draw) -> bytes:
    a = op.arg
    if a is None:
        return b""
    if op.name == "GLOBAL" or op.name in ("INST",):
        return draw(st.sampled_from(_NAMES)).encode() + b"\n" + draw(st.sampled_from(_NAMES)).encode() + b"\n"
    if a.n >= 0:
        if op.name in ("BINPUT", "BINGET", "LONG_BINPUT", "LONG_BINGET"):
            return draw(st.integers(0, 6)).to_bytes(a.n, "little")
        return draw(st.binary(min_size=a.n, max_size=a.n))
    if a.n == pickletools.UP_TO_NEWLINE:
        return draw(st.sampled_from(["0", "1", "'a'", "S", "7", "-3", "1.5"] + _NAMES)).encode() + b"\n"
    body = draw(st.sampled_from(_NAMES)).encode() if op.name.endswith("UNICODE") and draw(st.booleans()) \
        else draw(st.binary(max_size=12))
    width = {pickletools.TAKEN_FROM_ARGUMENT1: 1, pickletools.TAKEN_FROM_ARGUMENT4: 4,
             pickletools.TAKEN_FROM_ARGUMENT4U: 4, pickletools.TAKEN_FROM_ARGUMENT8U: 8}[a.n]
    return len(body).to_bytes(width, "little") + body


# Fragments that real exploits are made of, so the fuzz reaches find_class and REDUCE often.
_FRAGMENTS = [b"(", b"t", b"R", b"b", b"N", b")", b"}", b"]", b"K\x05", b"\x94", b"h\x00", b"h\x01", b"s", b"a", b"\x85"]


@st.composite
def opcode_streams(draw):
    parts = [b"\x80" + bytes([draw(st.integers(0, 5))])] if draw(st.booleans()) else []
    for _ in range(draw(st.integers(1, 30))):
        kind = draw(st.integers(0, 3))
        if kind == 0:  # any opcode of the table, with an argument of its kind
            code = draw(st.sampled_from(sorted(_BY_CODE)))
            parts.append(code + _arg_bytes(_BY_CODE[code], draw))
        elif kind == 1:  # a global by name, either way
            module, name = (draw(st.sampled_from(sorted(ALLOWED_NAMES))) if draw(st.booleans())
                            else (draw(st.sampled_from(_NAMES)), draw(st.sampled_from(_NAMES))))
            parts.append(_stack_global(module, name) if draw(st.booleans())
                         else b"c" + module.encode() + b"\n" + name.encode() + b"\n")
        else:
            parts.append(draw(st.sampled_from(_FRAGMENTS)))
    return b"".join(parts) + b"."


@pytest.mark.parametrize("layers", ["all", "names only"])
def test_fuzz_find_class_never_hands_out_anything_outside_the_table(layers, monkeypatch):
    """Each layer alone must hold: with the structural pre-scan switched off, find_class is what
    stands between the stream and the interpreter."""
    if layers == "names only":
        monkeypatch.setattr(safe_pickle, "_prescan", lambda data, path: None)
    reached = _fuzz()
    assert reached["find_class"] > 50 if layers == "names only" else reached["loaded"] > 20, reached


def _fuzz() -> dict[str, int]:
    reached = {"find_class": 0, "loaded": 0}

    @settings(max_examples=700, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    @given(opcode_streams())
    def run(data):
        _one(data, reached)

    run()
    return reached


def _one(monkeypatch_data: bytes, reached: dict[str, int]) -> None:
    handed: list[object] = []
    original = safe_pickle._RestrictedUnpickler.find_class

    def recording(self, module, name):
        value = original(self, module, name)
        handed.append(value)
        return value

    safe_pickle._RestrictedUnpickler.find_class = recording
    try:
        loads_restricted(monkeypatch_data, "fuzz.pkl", max_bytes=1 << 20)
        reached["loaded"] += 1
    except Exception:  # noqa: BLE001 - any refusal or malformed-pickle error is fine; what matters is below
        pass
    finally:
        safe_pickle._RestrictedUnpickler.find_class = original
    reached["find_class"] += len(handed)
    for value in handed:
        guard_method = getattr(value, "__func__", None)
        assert id(value) in _ALLOWED_OBJECTS or (
            guard_method is not None and guard_method.__name__ in _GUARD_METHODS
            and isinstance(value.__self__, safe_pickle._Guards)), value
    assert not os.path.exists(MARKER)


NUMPY1_FILES = sorted(glob.glob(os.path.join(os.path.dirname(__file__), "data", "trace_numpy1.26.4_protocol*.pickle")))


@pytest.mark.filterwarnings("ignore:numpy.core:DeprecationWarning")  # only the unrestricted reference load warns
@pytest.mark.parametrize("path", NUMPY1_FILES, ids=os.path.basename)
def test_traces_written_by_numpy_1_26_load(path):
    """Files pickled by a real numpy 1.26.4 (names under numpy.core; see data/): they load, and
    to the same values the unrestricted unpickler gives."""
    assert len(NUMPY1_FILES) == 3
    with open(path, "rb") as fh:
        data = fh.read()
    assert b"numpy.core" in data
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # never imports the deprecated numpy.core shim on numpy 2
        got = load_restricted(path)
    want = pickle.loads(data)
    state, ref = got[0][0], want[0][0]
    assert set(state) == set(ref)
    for k, v in ref.items():
        if isinstance(v, np.ndarray):
            assert state[k].dtype == v.dtype and state[k].flags.f_contiguous == v.flags.f_contiguous
            assert state[k].tolist() == v.tolist()
        else:
            assert state[k] == v and type(state[k]) is type(v)
