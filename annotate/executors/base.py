"""The executor interface: where units of work run (this process, a process pool, Ray tasks).

A unit of work is a module-level `fn(item, ctx)`: it writes its own staging files and returns a
small, picklable record. What every item shares (the source's options, the schema, the output
folder) is a `Context`, shipped once per run and cached per worker process by its token, instead
of pickled again with every episode. Items travel in chunks so that ten-millisecond episodes do
not pay a round trip each.

Every executor gives the same records for the same items, so the driver (which orders, stages
and writes) produces the same bytes whichever one ran them. A worker that dies (the OOM killer, a
SIGKILL, a C library that aborts) costs its items a retry; an item that keeps killing its worker
comes back as `WorkerDied` with the reason, and the driver rejects that episode alone.
"""

from __future__ import annotations

import os
import pickle
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Collection, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from annotate import interrupt

# Retries of a unit whose worker died (alone, after the death); then it is rejected with the reason.
DEFAULT_MAX_RETRIES = 1
# --episode-timeout: generous (a LIBERO episode with its first scene build takes 20-60 s on two busy
# cores, a generate attempt a few minutes at most), so only a hang reaches it.
DEFAULT_EPISODE_TIMEOUT = 600.0
# A unit stuck inside C code never sees the alarm: its worker process ends itself this long after.
TIMEOUT_GRACE_S = 10.0
# Every executor's per-worker memory limit (--max-worker-mb). LIBERO workers (MuJoCo + Mesa) reach
# 4.4 GB of heap and anonymous mappings, mostly reserved, not touched; below about that, GL context
# creation fails with GL_OUT_OF_MEMORY. 16 GiB leaves room for the simulators and still stops any
# allocation a bomb asks for (8 GiB arrays, 56 GB .npy headers).
DEFAULT_MAX_WORKER_MB = 16384


class ExecutorUnavailable(RuntimeError):
    """The executor cannot start (Ray missing, the cluster unreachable); nothing was annotated."""


@dataclass(frozen=True)
class WorkerDied:
    """An item whose worker process died every time it ran it."""

    reason: str


@dataclass(frozen=True)
class Context:
    """What every item of a map shares. `payload` is pickled bytes (local) or `[ObjectRef]` (Ray: a
    list, so that Ray hands the reference to the task instead of resolving it per task)."""

    token: str
    payload: Any


Handle = Any


class Executor(Protocol):
    kind: str  # "local" | "ray"
    workers: int  # parallel slots (on a cluster: its CPUs)
    is_open: bool  # between __enter__ and __exit__ (a command may open it before listing)
    open_s: float  # seconds __enter__ took (ray.init; the run record's startup_s, with `ready`)

    def ready(self) -> None:
        """Block until every worker has started and run its warm-up (`warm`), which __enter__
        only submits: the workers start while the driver lists and scans."""
        ...

    def __enter__(self) -> "Executor": ...

    def __exit__(self, *exc: object) -> None: ...

    def context(self, value: Any) -> Context: ...

    def submit(self, fn: Callable[[Any, Any], Any], items: Sequence[Any], ctx: Context) -> Handle:
        """Start `[fn(item, ctx.value) for item in items]` somewhere; `fn` must be module-level."""
        ...

    def wait(self, handles: Collection[Handle]) -> list[tuple[Handle, list[Any] | WorkerDied]]:
        """Block until at least one handle is done. Each done handle gives its records in item order
        (a `WorkerDied` in place of an item that kept killing its worker), or one `WorkerDied` for a
        whole chunk whose worker died (the caller retries its items one by one)."""
        ...


def chunk_size(n: int, workers: int, per_worker: int = 16, most: int = 32) -> int:
    """Items per task: one while there are few, up to `most` when there are many per worker (keeps
    `per_worker` chunks per worker, so the last ones still balance). Why up to 32: each task's
    round trip idles its worker until the driver hands it the next (the pool keeps no more chunks
    in flight than workers, so that a death implicates only running items): ~1 ms on the pool, ~3 ms
    on Ray (benchmarks/bench_task_overhead.py), against labels-only episodes of ~3 ms. Why 16 per
    worker: with 6, 2 Ray workers took 1.14x the pool's time on 120 JPEG episodes (the tail of
    10-episode tasks), with 16 1.03x."""
    return max(1, min(most, n // (max(1, workers) * per_worker)))


def warm(modules: Sequence[str], ctx: Any = None) -> int:
    """A worker's first task, run while the driver still lists and scans: import what every unit
    of work needs (pyarrow, av, the source), so that the map's first episodes do not pay for it.
    It holds its slot a moment, so that each of the warm-up tasks lands on a worker of its own."""
    import importlib

    for name in modules:
        importlib.import_module(name)
    time.sleep(0.2)
    return os.getpid()


def map_unordered(ex: Executor, fn: Callable[[Any, Any], Any], items: Sequence[Any], ctx: Context, *,
                  chunk: int = 1, window: int | None = None, feed: deque[Any] | None = None) -> Iterator[tuple[int, Any]]:
    """(index, record) for every item, in completion order; `window` chunks in flight at most
    (default twice the workers, so a slot never waits for the driver). A chunk that died whole is
    split: its items rerun alone, the innocent ones finish and only the guilty one is `WorkerDied`.
    `feed`: items the caller adds while the map runs (the run's data files, each cut once its
    episodes are staged); each goes out alone, ahead of the remaining items, and its index is
    len(items) + its place in the order fed."""
    window = window or 2 * max(1, ex.workers)
    extra: list[Any] = []
    # ranges, not lists: a list of indices would hold an int per episode for the whole map
    todo: list[Sequence[int]] = [range(i, min(i + chunk, len(items))) for i in range(0, len(items), chunk)]
    todo.reverse()  # pop() from the end = submit in item order
    inflight: dict[Handle, Sequence[int]] = {}

    def item(i: int) -> Any:
        return items[i] if i < len(items) else extra[i - len(items)]

    def refill() -> None:
        while feed:
            extra.append(feed.popleft())
            todo.append([len(items) + len(extra) - 1])
        while todo and len(inflight) < window:
            idx = todo.pop()
            inflight[ex.submit(fn, [item(i) for i in idx], ctx)] = idx

    while todo or inflight or feed:
        interrupt.check()
        refill()
        ready: list[tuple[int, Any]] = []
        for handle, result in ex.wait(list(inflight)):
            idx = inflight.pop(handle)
            if isinstance(result, WorkerDied):
                if len(idx) == 1:
                    ready.append((idx[0], result))
                else:
                    todo.extend([i] for i in reversed(idx))
                continue
            ready.extend(zip(idx, result, strict=True))
            for i in idx:
                if i >= len(items):
                    extra[i - len(items)] = None  # a fed item done: not kept for the rest of the map
        # The freed slots get their next chunks before the caller sees the results, so the time it
        # spends on them (the in-order writer) overlaps the workers instead of idling them.
        refill()
        yield from ready


def map_in_order(ex: Executor, fn: Callable[[Any, Any], Any], items: Sequence[Any], value: Any) -> list[Any]:
    """`[fn(item, value) for item in items]` on the executor, in item order; None for an item whose
    worker kept dying (a scan before the run: the item's own annotation reports it)."""
    out: list[Any] = [None] * len(items)
    for i, result in map_unordered(ex, fn, items, ex.context(value), chunk=chunk_size(len(items), ex.workers),
                                   window=getattr(ex, "window", None)):
        out[i] = None if isinstance(result, WorkerDied) else result
    return out


def run_one(ex: Executor, fn: Callable[[Any, Any], Any], item: Any, value: Any = None) -> Any:
    """`fn(item, value)` as one task on an opened executor: its record, or ExecutorUnavailable
    naming why its worker kept dying."""
    handle = ex.submit(fn, [item], ex.context(value))
    while True:
        for _, result in ex.wait([handle]):
            res = result if isinstance(result, WorkerDied) else result[0]
            if isinstance(res, WorkerDied):
                raise ExecutorUnavailable(res.reason)
            return res


# --------------------------------------------------------------------------- inside a worker

_CONTEXTS: dict[str, Any] = {}  # token -> the context's value, loaded once per worker process


def _load(token: str, payload: Any) -> Any:
    value = _CONTEXTS.get(token)
    if value is None:
        if isinstance(payload, bytes):  # pickled by our own driver, never input data
            value = pickle.loads(payload)
        else:
            import ray

            value = ray.get(payload[0])
        _CONTEXTS.clear()  # one run's context at a time: a reused Ray worker does not pile them up
        _CONTEXTS[token] = value
    return value


def _call(fn: Callable[[Any, Any], Any], items: Sequence[Any], token: str, payload: Any,
          timeout: float | None = None) -> list[Any]:
    """Run a chunk in a worker: the context loaded once per token, then `fn` on each item, each
    within `timeout` seconds (a `WorkerDied` naming the limit in place of one that takes longer)."""
    ctx = _load(token, payload)
    out = []
    for item in items:
        _test_kill_hook(item)
        out.append(timed(fn, item, ctx, timeout, own_process=True))
    return out


class _EpisodeTimeout(BaseException):
    """Raised by the alarm inside a unit past its time (BaseException: no `except Exception` of the
    unit's own code may swallow it)."""


def timeout_reason(timeout: float) -> str:
    return (f"took longer than --episode-timeout {timeout:g} s (a parser or simulator that hangs on this "
            "episode's files); check them, or rerun with a larger --episode-timeout")


def _on_alarm(signum: int, frame: Any) -> None:
    raise _EpisodeTimeout


def _end_this_process() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


class _Watchdog:
    """One thread per worker process that ends the process once an item has run past its deadline.

    Why one for the whole process rather than a timer per item: starting a thread and waiting for
    it to run cost each item two context switches, and on a busy machine each switch can hand the
    core to another process for a time slice (labels-only episodes take ~3 ms: 20,000 switches
    and a tenth of two workers' throughput on 10,000 of them). Arming and disarming only move the
    deadline; the thread wakes when the time it slept towards passes (then looks again), or when
    an item is armed with an earlier deadline than that (from idle, once)."""

    def __init__(self) -> None:
        self._reset()
        os.register_at_fork(after_in_child=self._reset)  # a forked worker starts its own thread

    def _reset(self) -> None:
        self._cond = threading.Condition()
        self._deadline: float | None = None
        self._wakes_at: float | None = None  # None: asleep until armed
        self._thread: threading.Thread | None = None

    def arm(self, seconds: float) -> None:
        with self._cond:
            if self._thread is None:
                self._thread = threading.Thread(target=self._watch, name="hyt-item-watchdog", daemon=True)
                self._thread.start()
            self._deadline = time.monotonic() + seconds
            if self._wakes_at is None or self._deadline < self._wakes_at:
                self._cond.notify()

    def disarm(self) -> None:
        with self._cond:
            self._deadline = None

    def _watch(self) -> None:
        cond = self._cond
        with cond:
            while True:
                self._wakes_at = self._deadline
                if self._deadline is not None and self._deadline <= time.monotonic():
                    _end_this_process()
                cond.wait(None if self._deadline is None else self._deadline - time.monotonic())


_WATCHDOG = _Watchdog()


def timed(fn: Callable[[Any, Any], Any], item: Any, ctx: Any, timeout: float | None, *, own_process: bool) -> Any:
    """`fn(item, ctx)`, or `WorkerDied(timeout_reason)` once it has run `timeout` seconds.

    A SIGALRM interrupts Python code (a parser's loop, a simulator stepping); in a worker process
    of its own (`own_process`), a unit stuck in C code that never returns to Python ends its
    process `TIMEOUT_GRACE_S` later, which the executor reports as a death past the limit. The
    alarm needs the main thread; elsewhere only the process watchdog applies."""
    if not timeout:
        _test_hang_hook(item)
        return fn(item, ctx)
    main = threading.current_thread() is threading.main_thread() and hasattr(signal, "setitimer")
    previous = signal.signal(signal.SIGALRM, _on_alarm) if main else None
    try:
        if own_process:
            _WATCHDOG.arm(timeout + TIMEOUT_GRACE_S)
        if main:
            signal.setitimer(signal.ITIMER_REAL, timeout)
        try:
            _test_hang_hook(item)
            return fn(item, ctx)
        finally:
            if main:
                signal.setitimer(signal.ITIMER_REAL, 0)
    except _EpisodeTimeout:
        return WorkerDied(timeout_reason(timeout))
    finally:
        if own_process:
            _WATCHDOG.disarm()
        if main:
            signal.signal(signal.SIGALRM, previous)


def died_reason(deaths: int, how: str, max_mb: int | None, seconds: float, timeout: float | None) -> str:
    """Why a unit whose worker died is rejected: past the time limit (its watchdog ended it), or
    the memory reasons of `death_reason`."""
    if timeout and seconds >= timeout:
        return timeout_reason(timeout)
    return death_reason(deaths, how, max_mb)


def _test_hang_hook(item: Any) -> None:
    """Tests only: hang on the episode HYT_TEST_HANG_KEY names, in Python (a parser's endless loop)
    or, with HYT_TEST_HANG_IN_C=1, as code that never returns to Python would (the alarm blocked in
    this thread, a sleep nothing interrupts). Never set in real runs."""
    key = os.environ.get("HYT_TEST_HANG_KEY")
    if not key or getattr(item, "key", None) != key:
        return

    if os.environ.get("HYT_TEST_HANG_IN_C") == "1":
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGALRM})
        time.sleep(10**6)  # one C call: the alarm goes to another thread, Python never runs the handler
    while True:
        time.sleep(0.05)


def _test_kill_hook(item: Any) -> None:
    """Tests only: SIGKILL this worker on the episode HYT_TEST_KILL_KEY names, once (while the file
    HYT_TEST_KILL_MARKER is absent) or every time (HYT_TEST_KILL_ALWAYS=1). Never set in real runs."""
    key = os.environ.get("HYT_TEST_KILL_KEY")
    if not key or getattr(item, "key", None) != key:
        return
    marker = os.environ.get("HYT_TEST_KILL_MARKER")
    if os.environ.get("HYT_TEST_KILL_ALWAYS") != "1":
        if not marker or Path(marker).exists():
            return
    if marker:
        try:
            Path(marker).touch()
        except OSError:
            pass
    os.kill(os.getpid(), signal.SIGKILL)


def death_reason(deaths: int, how: str, max_mb: int | None) -> str:
    """Why an episode was rejected after killing its worker `deaths` times, and what to do about it."""
    times = {1: "once", 2: "twice"}.get(deaths, f"{deaths} times")
    limit = f"limit {max_mb} MB" if max_mb else "no limit set"
    return (f"worker process {how} {times} while annotating this episode; likely out of memory ({limit}); "
            "check the episode's files, or give workers more memory (--max-worker-mb, fewer --workers), "
            "or more retries (--max-retries)")
