"""Ray core tasks: the same units of work on an embedded Ray or on a running cluster.

Core tasks rather than Ray Data: a unit writes its own staging files and returns a small record,
generate needs a feed that reacts to results (a cell stops at N successes), and Data adds nothing
for a worker that dies; Ray's own `max_retries` reruns a task whose worker died, and a task that
kills its worker every time comes back as `WorkerDied`. Nothing is uploaded: every node runs the
installed package, and input paths must be the same on every node (`ref.path` is absolute).
Ray reuses worker processes, so per-process caches (LIBERO scenes, the generate simulator) stay warm.
"""

from __future__ import annotations

import os
import pickle
import uuid
from collections.abc import Callable, Collection, Sequence
from pathlib import Path
from typing import Any

from annotate.executors.base import (DEFAULT_EPISODE_TIMEOUT, Context, ExecutorUnavailable, WorkerDied, _call,
                                     died_reason, warm)

_LIMITED = False  # this Ray worker process's memory limit is set


def _ray_call(fn: Callable[[Any, Any], Any], items: Sequence[Any], token: str, payload: Any,
              timeout: float | None = None) -> list[Any]:
    """`_call` in a Ray worker, after the memory limit and thread share the driver forwarded."""
    global _LIMITED
    if not _LIMITED:
        from annotate.executors.local import limit_memory

        mb = int(os.environ.get("HYT_MAX_WORKER_MB", "0") or 0)
        limit_memory(mb or None)
        from annotate.safe_console import escape_logging

        escape_logging()
        _LIMITED = True
    return _call(fn, items, token, payload, timeout)


class RayExecutor:
    """`workers` CPUs of an embedded Ray, or every CPU of the cluster at `address` ("auto", host:port)."""

    kind = "ray"

    def __init__(self, workers: int, *, address: str | None, max_retries: int, max_worker_mb: int | None,
                 preload: Sequence[str] = (), episode_timeout: float | None = DEFAULT_EPISODE_TIMEOUT) -> None:
        from annotate.executors.local import PRELOAD

        self.workers = workers
        self.episode_timeout = episode_timeout
        self._started: dict[Any, tuple[float, int]] = {}  # task -> (submitted at, items)
        self.window = 2 * workers
        self.address = address
        self.max_retries = max_retries
        self.max_mb = max_worker_mb
        self.preload = [*PRELOAD, *preload]
        self._remote: Any = None
        self._warmups: list[Any] = []
        self.is_open = False
        self.open_s = 0.0

    def __enter__(self) -> "RayExecutor":
        import time

        import annotate
        from annotate import interrupt

        try:
            # Ctrl-C waits for the import (a second or two): cut half-way, Ray's partly imported
            # modules printed an AttributeError traceback at exit
            with interrupt.deferred():
                import ray
        except ImportError:
            raise ExecutorUnavailable('--executor ray needs Ray: pip install "hyt-annotate[ray]"') from None

        t0 = time.perf_counter()

        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        # Ray workers are other interpreters: forward what decides their behaviour, nothing else.
        from annotate.executors.local import cpus

        root = str(Path(annotate.__file__).resolve().parents[1])
        env = {k: v for k, v in os.environ.items() if k.startswith("HYT_")}
        # FFmpeg threads: an embedded Ray shares this machine's cores as the local pool does; on a
        # cluster each task holds one CPU of a node this driver cannot see.
        threads = max(1, cpus() // self.workers) if self.address is None else 1
        env |= {"OMP_NUM_THREADS": "1", "HYT_WORKER_THREADS": str(threads), "HYT_MAX_WORKER_MB": str(self.max_mb or 0),
                "PYTHONPATH": os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))}
        common = dict(log_to_driver=False, runtime_env={"env_vars": env}, configure_logging=False)
        try:
            # Ctrl-C waits for the start to finish (seconds), then stops what started: cut in the
            # middle of ray.init, Ray was left half up (its teardown at exit crashed, signal 11)
            with interrupt.deferred():
                self._init(ray, common)
        except BaseException as exc:
            if ray.is_initialized():
                ray.shutdown()
            if interrupt.requested() and not isinstance(exc, KeyboardInterrupt):
                raise KeyboardInterrupt from None  # Ray's own processes got the Ctrl-C too, and said so
            raise
        self.is_open = True
        self.open_s = time.perf_counter() - t0
        return self

    def _init(self, ray: Any, common: dict[str, Any]) -> None:
        """ray.init (embedded or the cluster's), the remote function, one warm-up per CPU."""
        if self.address is None:
            # "local": always a new Ray of our own, never a cluster `ray start` left on this machine
            ray.init(address="local", num_cpus=self.workers, include_dashboard=False, _node_ip_address="127.0.0.1",
                     **common)
        else:
            try:
                ray.init(address=self.address, **common)
            except Exception as exc:  # no cluster there, a missing auth token, another Ray version
                raise ExecutorUnavailable(f"cannot reach the Ray cluster at --ray-address {self.address} ({exc}); start it "
                                   "with `ray start --head`, or leave --ray-address out for an embedded Ray") from None
            self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
            self.window = 2 * self.workers
        self._remote = ray.remote(num_cpus=1, max_retries=self.max_retries, retry_exceptions=False)(_ray_call)
        # One warm-up per CPU: Ray's workers import pyarrow, av and the source now, while the
        # driver lists, instead of on their first episodes (1-2 s each on a busy 2-core machine).
        ctx = Context(uuid.uuid4().hex, pickle.dumps(None))
        self._warmups = [self._remote.remote(warm, [self.preload], ctx.token, ctx.payload) for _ in range(self.workers)]

    def ready(self) -> None:
        import ray

        if self._warmups:
            ray.wait(self._warmups, num_returns=len(self._warmups))
            for ref in self._warmups:
                try:
                    ray.get(ref)
                except Exception:  # a worker that died warming up: the map's retries deal with it
                    pass
            self._warmups = []

    def __exit__(self, *exc: object) -> None:
        import ray

        if not self.is_open:  # closed already (the run closes an executor its command opened)
            return
        self.is_open = False
        self._warmups = []
        from annotate import interrupt

        # Ctrl-C on a cluster: stop the tasks in flight (disconnecting leaves them running). An
        # embedded Ray's shutdown ends its workers itself; force-cancelling there as well raced
        # Ray's own bookkeeping ("Tried to complete task that was not pending", the driver aborted
        # with exit 1 in about one run of six).
        if self.address is not None and (isinstance(exc[1], KeyboardInterrupt) or interrupt.requested()):
            for ref in list(self._started):
                try:
                    ray.cancel(ref, force=True)
                except Exception:  # finished meanwhile, or its worker is gone
                    pass
        self._started.clear()
        ray.shutdown()  # an embedded Ray stops; on a cluster the driver only disconnects

    def context(self, value: Any) -> Context:
        import ray

        return Context(uuid.uuid4().hex, [ray.put(value)])

    def submit(self, fn: Callable[[Any, Any], Any], items: Sequence[Any], ctx: Context) -> Any:
        import time

        ref = self._remote.remote(fn, list(items), ctx.token, ctx.payload, self.episode_timeout)
        self._started[ref] = (time.monotonic(), len(items))
        return ref

    def wait(self, handles: Collection[Any]) -> list[tuple[Any, list[Any] | WorkerDied]]:
        import ray

        import time

        ready, _ = ray.wait(list(handles), num_returns=1)
        done: list[tuple[Any, list[Any] | WorkerDied]] = []
        for ref in ready:
            submitted, items = self._started.pop(ref, (time.monotonic(), 1))
            try:
                done.append((ref, ray.get(ref)))
            except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
                    ray.exceptions.OutOfMemoryError, ray.exceptions.TaskUnschedulableError) as exc:
                how = f"died ({type(exc).__name__})"
                # Ray ran it 1 + max_retries times; each try that hung was ended by its watchdog
                per_try = (time.monotonic() - submitted) / (1 + self.max_retries)
                reason = died_reason(1 + self.max_retries, how, self.max_mb, per_try if items == 1 else 0.0,
                                     self.episode_timeout)
                done.append((ref, WorkerDied(reason)))
        return done
