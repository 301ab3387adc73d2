"""Worker processes of a run: a memory limit each, and a worker that dies costs its episode, not the run.

An episode made by an attacker (or a genuine one that is too big) can exhaust memory. Each worker
gets an address-space budget (`RLIMIT_DATA`: heap and anonymous mappings, which is what numpy,
bz2 and HDF5 allocate; unlike `RLIMIT_AS` it leaves alone the address space that GPU drivers and
allocators reserve without using), so an allocation past it raises MemoryError inside that
episode. What no limit catches (the OOM killer, a SIGKILL from outside, a C library that aborts)
kills the worker: the pool notices (BrokenProcessPool), every episode that was in flight is a
suspect, the pool is rebuilt, and each suspect is retried alone once. A suspect that kills its
worker again is rejected with the signal and the limit; the others are annotated as usual.

At most `workers` episodes are in flight at a time, so a death implicates only the episodes that
were actually running.
"""

from __future__ import annotations

import multiprocessing as mp
import resource
import signal
from collections import deque
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from annotate.episode import EpisodeRef

# LIBERO workers (MuJoCo + Mesa) reach 4.4 GB of heap and anonymous mappings, mostly reserved, not
# touched; below about that, GL context creation fails with GL_OUT_OF_MEMORY. 16 GiB leaves room for
# the simulators and still stops any allocation a bomb asks for (8 GiB arrays, 56 GB .npy headers).
DEFAULT_MAX_WORKER_MB = 16384

_limit_mb: int | None = None  # this process's limit, once limit_memory ran in it


def limit_memory(max_mb: int | None) -> None:
    """Cap this process's heap and anonymous memory at `max_mb` MiB (runs first in every worker).
    Workers also ignore Ctrl-C: the main process stops the run and reports how far it got."""
    global _limit_mb
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if not max_mb:
        return
    soft, hard = resource.getrlimit(resource.RLIMIT_DATA)
    want = max_mb << 20
    if hard != resource.RLIM_INFINITY:
        want = min(want, hard)
    resource.setrlimit(resource.RLIMIT_DATA, (want, hard))
    _limit_mb = max_mb


def out_of_memory_reason() -> str:
    """The reject reason for a MemoryError inside an episode, naming the limit when there is one."""
    if _limit_mb:
        return (f"ran out of memory under the worker limit of {_limit_mb} MB; if this episode is genuine, "
                "rerun with a larger --max-worker-mb")
    return "ran out of memory"


def death_reason(exitcode: int | None, max_mb: int | None) -> str:
    """Why an episode was rejected after killing its worker twice, and what to do about it."""
    if exitcode is not None and exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = "unknown"
        how = f"died (signal {-exitcode}, {name})"
    else:
        how = f"exited with status {exitcode}"
    limit = f"limit {max_mb} MB" if max_mb else "no limit set"
    return (f"worker process {how} twice while annotating this episode; likely out of memory ({limit}); "
            "check the episode's files, or give workers more memory (--max-worker-mb, fewer --workers)")


def _alone(conn: Any, work: Callable[..., dict[str, Any]], ref: EpisodeRef, args: tuple[Any, ...],
           max_mb: int | None) -> None:
    limit_memory(max_mb)
    conn.send(work(ref, *args))
    conn.close()


def _run_alone(ctx: Any, work: Callable[..., dict[str, Any]], ref: EpisodeRef, args: tuple[Any, ...],
               max_mb: int | None) -> tuple[dict[str, Any] | None, int | None]:
    """Run one episode in a process of its own: (result, None), or (None, exit code) if it died."""
    receiver, sender = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_alone, args=(sender, work, ref, args, max_mb), daemon=True)
    proc.start()
    sender.close()
    try:
        result = receiver.recv()
    except EOFError:
        result = None
    finally:
        receiver.close()
        proc.join()
    return (result, None) if result is not None else (None, proc.exitcode)


def _run_pool(ctx: Any, work: Callable[..., dict[str, Any]], todo: deque[EpisodeRef], args: tuple[Any, ...],
              workers: int, max_mb: int | None, done: Callable[[dict[str, Any]], None]) -> list[EpisodeRef]:
    """Annotate from `todo` until it is empty or a worker dies; return the episodes lost in flight."""
    lost: list[EpisodeRef] = []
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=limit_memory, initargs=(max_mb,)) as pool:
        inflight: dict[Any, EpisodeRef] = {}
        try:
            lost = _drain(pool, work, todo, args, workers, inflight, done)
        except BaseException:  # Ctrl-C or a full disk: let running episodes finish staging, start no more
            pool.shutdown(wait=True, cancel_futures=True)
            raise
    return lost


def _drain(pool: ProcessPoolExecutor, work: Callable[..., dict[str, Any]], todo: deque[EpisodeRef],
           args: tuple[Any, ...], workers: int, inflight: dict[Any, EpisodeRef],
           done: Callable[[dict[str, Any]], None]) -> list[EpisodeRef]:
    """Keep `workers` episodes in flight until `todo` is empty or the pool breaks; the lost ones."""
    lost: list[EpisodeRef] = []
    while todo or inflight:
        while todo and len(inflight) < workers:
            ref = todo.popleft()
            inflight[pool.submit(work, ref, *args)] = ref
        finished, _ = wait(inflight, return_when=FIRST_COMPLETED)
        broken = False
        for fut in finished:
            ref = inflight.pop(fut)
            try:
                done(fut.result())
            except BrokenProcessPool:
                lost.append(ref)
                broken = True
        if broken:  # every other future of a broken pool fails too; keep what finished before
            wait(inflight)
            for fut, ref in inflight.items():
                if isinstance(fut.exception(), BrokenProcessPool):
                    lost.append(ref)
                else:
                    done(fut.result())
            return lost
    return lost


def map_episodes(work: Callable[..., dict[str, Any]], refs: list[EpisodeRef], args: tuple[Any, ...], *,
                 workers: int, max_mb: int | None, done: Callable[[dict[str, Any]], None],
                 died: Callable[[EpisodeRef, str], dict[str, Any]]) -> None:
    """Call `done(work(ref, *args))` for every ref, in `workers` processes; an episode whose worker
    dies in the pool and again alone goes to `done(died(ref, reason))` instead."""
    ctx = mp.get_context("forkserver")
    order = {ref.key: i for i, ref in enumerate(refs)}
    todo = deque(refs)
    while todo:
        lost = _run_pool(ctx, work, todo, args, workers, max_mb, done)
        for ref in sorted(lost, key=lambda r: order[r.key]):
            result, exitcode = _run_alone(ctx, work, ref, args, max_mb)
            done(result if result is not None else died(ref, death_reason(exitcode, max_mb)))
