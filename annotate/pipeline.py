"""refs -> workers -> staging -> shards: the run, its resume, its rejects and its progress.

`annotate_episode(ref, options) -> AnnotatedEpisode | EpisodeError` is the unit of work; this
module maps it over the selected episodes (inline for one worker, a process pool otherwise),
stages each result, and hands the staged episodes to the writer in the selection's order, each
as soon as every one before it is staged, so the shards are written while the map still runs. A
rerun of the same command skips every episode whose staged result is still current, so a killed
run resumes where it stopped and ends with the same shards as an uninterrupted one.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import pyarrow as pa
from rich.console import Console
from annotate.redact import safe
from annotate.safe_console import SafeConsole
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from annotate import __version__
from annotate.shards.dataset import BUILDING, MANIFEST, Assembler, DatasetSpec, episode_table, read_manifest
from annotate.shards.staging import STAGING, Staging
from annotate.shards.datafile import FileContext, WriteJob, write_data_file
from annotate.shards.lock import LOCK, LockHeld, RunLock
from annotate.shards.store import LocalStore, Store, open_store
from annotate.episode import EpisodeError, EpisodeRef
from annotate.shards.schema import frame_schema
from annotate.shards.stats import image_stats_record
from annotate.shards.schema import IMAGE_TYPE
from annotate.run_changes import describe_changes
from annotate.progress import StepsBar, listening, rate_text
from annotate.sources.base import SourceSpec, Stage
from annotate.subset import composition
from annotate.executors.base import DEFAULT_MAX_WORKER_MB, Executor, WorkerDied, chunk_size, map_unordered
from annotate.executors.factory import make_executor
from annotate.executors.local import out_of_memory_reason

EXIT_OK, EXIT_USAGE, EXIT_REJECTS = 0, 2, 3


class UsageError(Exception):
    """A problem with the command line or the output folder; nothing was written."""


class Interrupted(Exception):
    """Ctrl-C: the run stopped; `staged` of `total` episodes are kept for the rerun."""

    def __init__(self, out: Path | str, staged: int, total: int) -> None:
        self.out, self.staged, self.total = out, staged, total
        super().__init__(f"interrupted: {staged} of {total} episodes staged in {out}; run the same command again to finish")


class OutputError(Exception):
    """--out cannot be written (read-only, not a folder, disk full); `staged` episodes are kept."""

    def __init__(self, out: Path | str, exc: OSError, staged: int, total: int) -> None:
        self.out, self.staged, self.total = out, staged, total
        self.errno = exc.errno
        self.path = exc.filename or out
        super().__init__(f"cannot write {self.path} ({exc.strerror or exc})")


class WriteFailed(Exception):
    """A data file could not be written (its worker kept dying); the staged episodes are kept."""

    def __init__(self, message: str, out: Path | str = "", staged: int = 0, total: int = 0) -> None:
        self.out, self.staged, self.total = out, staged, total
        super().__init__(message)

    def __str__(self) -> str:
        kept = f"; {self.staged} of {self.total} episodes are staged in {self.out} and kept" if self.total else ""
        return f"{self.args[0]}{kept}; run the same command again to finish"


@dataclass
class RunSummary:
    out: Path | str
    listed: int
    selected: int
    annotated: int
    rejected: int
    frames: int
    resumed: int
    elapsed_s: float
    rejects: list[dict[str, str]] = field(default_factory=list)
    already_complete: bool = False
    restaged: int = 0  # staged results that had changed since staged (their digest), annotated again

    @property
    def exit_code(self) -> int:
        return EXIT_REJECTS if self.rejected else EXIT_OK

    @property
    def episodes_per_s(self) -> float:
        done = self.annotated + self.rejected - self.resumed
        return done / self.elapsed_s if self.elapsed_s > 0 else 0.0


def run_identity(spec: SourceSpec, keys: list[str], selection: dict[str, Any]) -> dict[str, Any]:
    """What makes two runs produce the same dataset: source, options, the episodes, versions."""
    return {"source": spec.name, "options": spec.options_dict, "selection": selection, "keys": keys,
            "tool": __version__, "schema": frame_schema().version}


def run_fingerprint(spec: SourceSpec, keys: list[str], selection: dict[str, Any]) -> str:
    blob = json.dumps(run_identity(spec, keys, selection), sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


@dataclass(frozen=True)
class WorkContext:
    """What every episode of a run shares, shipped to each worker once (not with every episode).
    `progress_dir`: where workers report steps (HYT_PROGRESS_DIR), set per process from here so
    that it reaches pool and Ray workers started before the bar was."""

    spec: SourceSpec
    schema: pa.Schema
    out: str
    files: FileContext | None = None
    progress_dir: str | None = None


def _work_in(item: EpisodeRef | WriteJob, ctx: WorkContext) -> dict[str, Any]:
    """The executors' unit of work: one episode annotated and staged, or one data file written
    from staged episodes (the same map runs both, so files are written while episodes still are)."""
    if isinstance(item, WriteJob):
        assert ctx.files is not None
        return write_data_file(item, ctx.files)
    _progress_to(ctx.progress_dir)
    return _work(item, ctx.spec, ctx.schema, ctx.out)


def _progress_to(folder: str | None) -> None:
    from annotate.progress import ENV

    if folder:
        os.environ[ENV] = folder
    else:
        os.environ.pop(ENV, None)


def _stage_in(ref: EpisodeRef, ctx: tuple[Any, Any]) -> Any:
    """A declared stage's map, as an executor's unit of work (`ctx`: the map and its context; the
    reduce stays in the driver)."""
    stage_map, context = ctx
    return stage_map(ref, context)


def _work(ref: EpisodeRef, spec: SourceSpec, schema: pa.Schema, out: Path | str) -> dict[str, Any]:
    """Annotate and stage one episode (runs in a worker process). Returns its small sidecar."""
    staging = Staging(out)
    start = time.perf_counter()
    try:
        ep = spec.annotate(ref, spec.options)
        table = episode_table(ep.columns, schema)
    except EpisodeError as exc:
        sidecar = {"key": ref.key, "signature": ref.signature, "file": exc.file, "reason": exc.reason}
        staging.write_reject(ref.key, sidecar)
        return sidecar | {"status": "rejected"}
    except MemoryError:  # past the worker's --max-worker-mb: this episode fails alone
        return _reject(staging, ref, str(ref.path), out_of_memory_reason())
    except Exception as exc:  # a bug or an input we did not foresee: report it, keep going
        sidecar = {"key": ref.key, "signature": ref.signature, "file": str(ref.path),
                   "reason": f"unexpected error {type(exc).__name__}: {exc}",
                   "traceback": traceback.format_exc(limit=6)}
        staging.write_reject(ref.key, sidecar)
        return sidecar | {"status": "rejected"}
    # Image statistics here (decoding the sampled frames is the costly part); the numeric ones
    # the data file's writer computes from the staged table, once.
    cameras = {f.name: image_stats_record(table.column(f.name).combine_chunks().field("bytes").to_pylist())
               for f in schema if f.type == IMAGE_TYPE}
    sidecar = {"key": ref.key, "signature": ref.signature, "task": ep.task, "length": ep.length,
               "episode": ep.episode, **({"image_stats": cameras} if cameras else {})}
    sidecar["seconds"] = round(time.perf_counter() - start, 4)
    staged_bytes = staging.write_ok(ref.key, table, sidecar)
    # the driver keeps only the summary: the statistics stay on disk for the writer, not pickled back
    return _summary_of(sidecar) | {"status": "ok", "seconds": sidecar["seconds"], "bytes": staged_bytes}


def _reject(staging: Staging, ref: EpisodeRef, file: str, reason: str, transient: bool = False) -> dict[str, Any]:
    """`transient`: the worker died, not the episode's fault for sure; a resumed run tries it again."""
    sidecar = {"key": ref.key, "signature": ref.signature, "file": file, "reason": reason}
    if transient:
        sidecar["transient"] = True
    staging.write_reject(ref.key, sidecar)
    return sidecar | {"status": "rejected"}


def _is_ours(out: Path | str | Store) -> bool:
    store = open_store(out)
    return (read_manifest(store) is not None or Staging(store).exists()
            or (store.local_root is not None and (store.local_root / BUILDING).exists()))


def _check_out(out: Path | str | Store, fingerprint: str, overwrite: bool, identity: dict[str, Any] | None = None) -> str:
    """Decide what to do with the output folder: 'fresh', 'resume' or 'complete'."""
    store = open_store(out)
    manifest = read_manifest(store)
    staging = Staging(store)
    ours = _is_ours(store)
    if overwrite and ours:
        store.delete(MANIFEST)  # first: a dataset half deleted is never taken for complete
        for name in ("data", "meta", STAGING, BUILDING):
            store.delete_tree(name)
        return "fresh"
    if manifest is not None and manifest.get("complete") and not staging.exists():
        if manifest.get("fingerprint") == fingerprint:
            return "complete"
        changed = f" ({describe_changes(manifest, identity)})" if identity is not None else ""
        raise UsageError(
            f"--out {store.location} already holds a dataset made with other options or episodes{changed}; "
            "pass --overwrite to replace it, or choose another --out"
        )
    if staging.exists():
        if staging.run().get("fingerprint") == fingerprint:
            return "resume"
        raise UsageError(
            f"--out {store.location} holds an interrupted run with other options or episodes; rerun that "
            "command to finish it, or pass --overwrite to start over"
        )
    return "fresh"


@contextmanager
def _exclusive(store: Store) -> Iterator[RunLock]:
    """One run per output at a time, on this host or any other (a lease: shards/lock.py)."""
    try:
        lock = RunLock(store, what="annotate run")
        lock.acquire()
    except LockHeld as exc:
        raise UsageError(str(exc)) from None
    try:
        yield lock
    finally:
        lock.release()


def run(
    spec: SourceSpec,
    selected: list[EpisodeRef],
    out: Path | str,
    *,
    workers: int,
    listed: int,
    listing_rejects: list[dict[str, str]],
    selection: dict[str, Any],
    input_path: Path,
    command: str,
    file_mb: float = 100.0,
    max_worker_mb: int | None = DEFAULT_MAX_WORKER_MB,
    overwrite: bool = False,
    console: Console | None = None,
    progress: bool = True,
    stages: Sequence[Stage] = (),
    executor: Executor | None = None,
) -> RunSummary:
    """Annotate `selected` into `out`. `executor` says where episodes and stages run; left out, a
    local pool of `workers` processes. Same bytes. Run closes it at the end (opening it first unless
    a command already did, before listing): on Ctrl-C the workers finish staging what they hold
    before the run counts what is staged.
    `out`: a folder, or a filesystem URI (s3://bucket/prefix, gs://, file://; shards/store.py)."""
    start = time.perf_counter()
    console = console or SafeConsole(stderr=True)
    try:
        store = open_store(out)
    except ValueError as exc:
        raise UsageError(f"--out {out}: {exc}") from None
    keys = [r.key for r in selected]
    if executor is None:
        executor = make_executor("local", workers, max_worker_mb=max_worker_mb, preload=[spec.annotate.__module__])
    try:
        _check_empty_or_ours(store)  # on an object store the first request: a bad bucket or endpoint fails here
        # opened first: an executor that cannot start is a usage error, nothing written
        with _closing(executor) if executor.is_open else executor:
            startup_s = executor.open_s
            return _run_locked(spec, selected, store, keys, start, console, workers=workers, listed=listed,
                               listing_rejects=listing_rejects, selection=selection, input_path=input_path,
                               command=command, file_mb=file_mb, max_worker_mb=max_worker_mb, overwrite=overwrite,
                               progress=progress, stages=stages, executor=executor, startup_s=startup_s)
    except KeyboardInterrupt:
        _drop_partial_writes(store)
        raise Interrupted(out, _staged(out, keys), len(keys)) from None
    except WriteFailed as exc:
        raise WriteFailed(exc.args[0], out, _staged(out, keys), len(keys)) from None
    except OSError as exc:
        raise OutputError(out, exc, _staged(out, keys), len(keys)) from None


def _check_empty_or_ours(store: Store) -> None:
    """A usage error for an --out that is a file, or holds something that is not ours."""
    root = store.local_root
    if root is not None and root.exists() and not root.is_dir():
        raise UsageError(f"--out {store.location} is a file, not a folder; choose another --out")
    if root is not None and not root.exists():
        return
    if _is_ours(store):
        return
    if root is not None:
        foreign = any(not p.name.startswith(LOCK) for p in root.iterdir())  # a lease, or its temporary file
    else:
        try:
            foreign = any(not k.startswith(LOCK) for k in store.list(""))
        except OSError as exc:
            raise UsageError(f"--out {store.location}: cannot list it ({exc}); check the bucket, the "
                             "credentials (AWS_* variables) and the endpoint") from None
    if foreign:
        raise UsageError(f"--out {store.location} is not empty and holds no hyt-annotate dataset; choose another folder")


def _where(store: Store) -> Path | str:
    """The output as the user named it: a folder's Path, or the URI."""
    return store.local_root if isinstance(store, LocalStore) else store.location


@contextmanager
def _closing(executor: Executor) -> Iterator[Executor]:
    """An executor opened before the run, closed by it as `with executor:` would."""
    try:
        yield executor
    except BaseException as exc:
        executor.__exit__(type(exc), exc, exc.__traceback__)
        raise
    executor.__exit__(None, None, None)


def _drop_partial_writes(store: Store) -> None:
    """Temporary files of staging writes that Ctrl-C stopped midway (their workers were ended):
    the staged results themselves are whole or absent, never half-written."""
    root = store.local_root
    if root is None or not (root / STAGING).is_dir():
        return
    temps = [*(root / STAGING).rglob(".*.tmp*"), *(root / STAGING / "tmp").glob("*.parquet.tmp")]  # + data files' writers'
    for tmp in temps:
        try:
            tmp.unlink()
        except OSError:
            pass


def _staged(out: Path | str | Store, keys: list[str]) -> int:
    try:
        return Staging(out).staged(keys)
    except OSError:
        return 0


def _run_locked(spec: SourceSpec, selected: list[EpisodeRef], out: Store, keys: list[str], start: float,
                console: Console, *, workers: int, listed: int, listing_rejects: list[dict[str, str]],
                selection: dict[str, Any], input_path: Path, command: str, file_mb: float,
                max_worker_mb: int | None, overwrite: bool, progress: bool, stages: Sequence[Stage],
                executor: Executor, startup_s: float) -> RunSummary:
    fingerprint = run_fingerprint(spec, keys, selection)
    with _exclusive(out) as lock:
        state = _check_out(out, fingerprint, overwrite, run_identity(spec, keys, selection))
        if state == "complete":
            m = read_manifest(out)
            c = m["counts"]
            return RunSummary(_where(out), c["listed"], c["selected"], c["annotated"], c["rejected"], c["frames"],
                              resumed=c["annotated"] + c["rejected"], elapsed_s=time.perf_counter() - start,
                              rejects=m["rejects"], already_complete=True)
        staging = Staging(out)
        if state == "fresh":
            staging.begin({"fingerprint": fingerprint, "source": spec.name, "started": _now()})
        schema = spec.schema()

        sidecars: dict[str, dict[str, Any]] = {}
        pending: list[EpisodeRef] = []
        staged = staging.sidecars(keys)  # one listing of the staging prefix, not one lookup per episode
        changed = 0  # staged results edited since their worker wrote them: annotated again
        for ref in selected:
            sc = staged.pop(ref.key, None)
            if sc is not None and sc.get("signature") == ref.signature and not sc.get("transient"):
                if staging.intact(ref.key, sc):
                    sidecars[ref.key] = _summary_of(sc)
                    continue
                changed += 1
            pending.append(ref)
        del staged
        resumed = len(sidecars)
        resumed_ok = sum(1 for s in sidecars.values() if s["status"] == "ok")
        t0 = time.perf_counter()
        executor.ready()  # the workers' start-up, begun when it opened, overlapped the listing and this scan
        timings: dict[str, float] = {"startup_s": round(startup_s + time.perf_counter() - t0, 3)}
        t0 = time.perf_counter()
        _run_stages(executor, stages, pending, console, progress)
        timings["stages_s"] = round(time.perf_counter() - t0, 3)
        dataset_spec = DatasetSpec(spec.name, spec.fps, spec.robot_type, schema, spec.feature_names,
                                   spec.image_size if spec.with_images else None, file_mb, spec.image_shapes)
        feed: deque[WriteJob] = deque()
        fed: list[str] = []  # the data file of each job fed, in order

        def submit(job: WriteJob) -> None:
            feed.append(job)
            fed.append(job.path)  # for messages; the job itself (every key of its file) is not kept

        assembler = Assembler(out, dataset_spec, spec.episode_fields, submit=submit,
                              counted_fields=spec.counted_fields, check=_lease_check(lock))
        writer = _InOrder(assembler, keys, sidecars)
        files = FileContext(out.location, schema, tuple(spec.episode_fields), tuple(spec.counted_fields), lock.run_id)
        t0 = time.perf_counter()
        writer.feed()  # a resumed run's staged prefix goes in before the first new episode
        worker_s = _map(executor, WorkContext(spec, schema, out.location, files), pending, sidecars, console, progress,
                        total=len(selected), done=resumed, writer=writer, feed=feed, fed=fed)
        timings["map_s"] = round(time.perf_counter() - t0, 3)
        timings["write_s"] = round(writer.seconds, 3)  # the part of map_s the driver spent planning files and merging
        timings["worker_seconds"] = round(worker_s, 3)

        for r in listing_rejects:
            r.setdefault("stage", "listing")
        rejects = list(listing_rejects) + writer.rejects
        annotated = assembler.episodes
        frames = assembler.offset
        elapsed = time.perf_counter() - start
        done_now = annotated - resumed_ok  # written, not attempted
        manifest = {
            "tool": "hyt-annotate",
            "tool_version": __version__,
            "schema_version": frame_schema().version,
            "source": spec.name,
            "input": str(input_path),
            "command": command,
            "options": spec.options_dict,
            "fingerprint": fingerprint,
            "selection": {**selection, "composition": composition(selected, spec.strata), "strata": list(spec.strata.levels)},
            "counts": {"listed": listed, "selected": len(selected), "annotated": annotated,
                       "rejected": len(rejects), "frames": frames},
            "rejects": rejects,
            **({"episode_counts": {f: dict(sorted(c.items())) for f, c in assembler.counts.items()}}
               if spec.counted_fields else {}),
            "source_fingerprints": None,  # streamed in by the writer, in episode order
            "run": {"executor": executor.kind, "workers": executor.workers, **timings, "started": staging.run().get("started"), "finished": _now(),
                    "resumed_episodes": resumed, "restaged_episodes": changed, "annotated_this_run": done_now,
                    "rejected_this_run": len(pending) - done_now,
                    "elapsed_s": round(elapsed, 3),
                    "episodes_per_s": round(len(pending) / elapsed, 3) if elapsed > 0 else None},
        }
        assembler.finish(manifest)
        staging.remove()
    return RunSummary(_where(out), listed, len(selected), annotated, len(rejects), frames, resumed,
                      time.perf_counter() - start, rejects, restaged=changed)


def _lease_check(lock: RunLock) -> Callable[[], None]:
    """The check the writer runs before it publishes: a run whose lease another run took over
    (it stalled past the lease's limit) stops with a usage error instead of writing."""
    def check() -> None:
        try:
            lock.check()
        except LockHeld as exc:
            raise UsageError(str(exc)) from None
    return check


class _InOrder:
    """Feeds the writer the longest prefix of the run's keys whose results are in (`sidecars`),
    each key once, in order: the data files get the same episodes in the same order whatever
    order the workers finish in. A key's result is dropped once it is fed (the writer keeps what
    the meta files need), so the driver holds results only for episodes finished out of order;
    the rejects are kept for the manifest."""

    def __init__(self, assembler: Assembler, keys: list[str], sidecars: dict[str, dict[str, Any]]) -> None:
        self.assembler, self.keys, self.sidecars = assembler, keys, sidecars
        self.next = 0
        self.seconds = 0.0
        self.rejects: list[dict[str, str]] = []

    def feed(self) -> None:
        t0 = time.perf_counter()
        keys, sidecars = self.keys, self.sidecars
        while self.next < len(keys) and keys[self.next] in sidecars:
            key = keys[self.next]
            s = sidecars.pop(key)
            if s["status"] == "ok":
                self.assembler.add(key, s["length"], s["task"], s["bytes"], s.get("source_fingerprint"))
            else:
                self.rejects.append({"episode": key, "file": s["file"], "reason": s["reason"], "stage": "annotation"})
            self.next += 1
        if self.next == len(keys):
            self.assembler.close_file()  # the last, partly filled, data file
        self.seconds += time.perf_counter() - t0

    def written(self, record: dict[str, Any]) -> None:
        t0 = time.perf_counter()
        if record["status"] == "lease_lost":
            raise UsageError(f"this run's lease was taken over by another run ({record['reason']}); this run "
                             "stops without publishing more - let that run finish")
        self.assembler.written(record)
        self.seconds += time.perf_counter() - t0


def _map(ex: Executor, wc: WorkContext, pending: list[EpisodeRef], sidecars: dict[str, dict[str, Any]],
         console: Console, show: bool, total: int, done: int, writer: _InOrder, feed: deque[WriteJob],
         fed: list[str]) -> float:
    """Annotate and stage `pending` on the executor, and write the data files the writer cuts
    from them (`feed`) in the same map, as soon as each is cut; returns the seconds the workers
    spent. The writer sees each result while the workers already hold their next chunks. `fed`:
    the data file of every job put on the feed, in order (map_unordered numbers them after `pending`)."""
    columns = [TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.fields[count]}"),
               TextColumn("{task.fields[rate]}"), TextColumn("{task.fields[rejected]}"),
               TimeElapsedColumn(), TextColumn("ETA {task.fields[eta]}")]
    started = time.perf_counter()
    rejected = len(writer.rejects) + sum(1 for s in sidecars.values() if s["status"] == "rejected")
    worker_s = 0.0
    staging = Staging(wc.out)
    finished = done
    with Progress(*columns, console=console, disable=not show, transient=False) as bar:
        task = bar.add_task(f"annotate {wc.spec.name}", total=total, completed=done, rate="-", eta="-:--:--",
                            count=f"{done}/{total}", rejected=f"rejected {rejected}")
        steps = StepsBar(bar, len(pending), started, task)
        if not pending and not feed:
            return worker_s
        root = staging.store.local_root
        # Step reports are local files: on an object store only this host's workers report them.
        with (nullcontext(root / STAGING / "progress") if root is not None
              else tempfile.TemporaryDirectory(prefix="hyt-progress-")) as progress_dir, \
                (listening(Path(progress_dir), steps.poll) if show and pending else nullcontext()):
            wc = replace(wc, progress_dir=str(progress_dir) if show else None)
            ctx = ex.context(wc)
            try:
                chunk = chunk_size(len(pending), ex.workers)
                for i, result in map_unordered(ex, _work_in, pending, ctx, chunk=chunk, window=getattr(ex, "window", None),
                                               feed=feed):
                    if i >= len(pending):  # a data file
                        if isinstance(result, WorkerDied):
                            path = fed[i - len(pending)]
                            if "--episode-timeout" in result.reason:  # the limit is per item: a data file is one
                                raise WriteFailed(f"writing {path} took longer than --episode-timeout; rerun with a "
                                                  "larger --episode-timeout, or a lower --file-mb (fewer episodes per file)")
                            how = result.reason.split(" while ", 1)[0]
                            raise WriteFailed(f"the worker writing {path} died: {how}; likely out "
                                              "of memory (give workers more with --max-worker-mb, or lower --file-mb)")
                        writer.written(result)
                        continue
                    if isinstance(result, WorkerDied):
                        ref = pending[i]
                        result = _reject(staging, ref, str(ref.path), result.reason, transient=True)
                    sidecars[result["key"]] = _summary_of(result)
                    worker_s += result.get("seconds", 0.0)
                    rejected += result["status"] == "rejected"
                    finished += 1
                    bar.update(task, advance=1, count=f"{finished}/{total}",
                               rate=rate_text(finished - done, time.perf_counter() - started, "episode"),
                               rejected=f"rejected {rejected}")
                    writer.feed()
            finally:
                _progress_to(None)  # inline runs set it in this process
    return worker_s


STAGE_BATCH = 256  # episodes a stage maps before it reduces (bounds the results held in memory)


def _run_stages(ex: Executor, stages: Sequence[Stage], pending: list[EpisodeRef], console: Console, show: bool) -> None:
    """Run the source's declared stages over the episodes still to annotate, batch by batch, on
    the executor: map each ref (None = skip it, and so is one whose worker died: its labelling
    reports why), then reduce the batch's results in ref order, in the driver. Only pending
    episodes: a resumed or complete run asks for nothing again."""
    for stage in stages:
        columns = [TextColumn(f"[bold]{stage.name}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()]
        with Progress(*columns, console=console, disable=not show, transient=False) as bar:
            task = bar.add_task(stage.name, total=len(pending))
            ctx = ex.context((stage.map, stage.context))
            for start in range(0, len(pending), STAGE_BATCH):
                batch = pending[start:start + STAGE_BATCH]
                results: list[Any] = [None] * len(batch)
                for i, r in map_unordered(ex, _stage_in, batch, ctx, window=getattr(ex, "window", None)):
                    results[i] = None if isinstance(r, WorkerDied) else r
                stage.reduce([r for r in results if r is not None])
                bar.update(task, advance=len(batch))


def _summary_of(sidecar: dict[str, Any]) -> dict[str, Any]:
    """What the run keeps in memory of a staged episode: the writer rereads the rest from disk, so
    memory stays flat in the number of episodes."""
    keep = ("key", "status", "length", "file", "reason", "signature", "task", "bytes")
    out = {k: sidecar[k] for k in keep if k in sidecar}
    out["source_fingerprint"] = (sidecar["source_fingerprint"] if "source_fingerprint" in sidecar
                                 else sidecar.get("episode", {}).get("source_fingerprint"))
    return out


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def print_summary(summary: RunSummary, console: Console) -> None:
    """The end-of-run report: counts, rejects with reasons, throughput, where the data is."""
    from rich.table import Table

    t = Table(title=safe(f"annotate -> {summary.out}"), show_header=False, box=None)
    if summary.already_complete:
        t.add_row("status", "already complete (same input and options); nothing to do")
    t.add_row("episodes listed", str(summary.listed))
    t.add_row("episodes selected", str(summary.selected))
    t.add_row("annotated", f"[green]{summary.annotated}[/]")
    t.add_row("rejected", f"[red]{summary.rejected}[/]" if summary.rejected else "0")
    t.add_row("frames", str(summary.frames))
    if summary.resumed and not summary.already_complete:
        t.add_row("resumed", f"{summary.resumed} episodes were already staged by an earlier run")
    if summary.restaged:
        t.add_row("re-annotated", f"[yellow]{summary.restaged} staged episodes had changed since an earlier run "
                                  "staged them (their digest did not match); annotated again[/]")
    if not summary.already_complete:
        done = summary.annotated + summary.rejected - summary.resumed
        t.add_row("throughput", f"{rate_text(done, summary.elapsed_s, 'episode')}, {summary.elapsed_s:.1f} s in all")
    console.print(t)
    for r in summary.rejects[:20]:
        console.print(f"  [red]rejected[/] {r['episode']}: {r['file']}: {r['reason']}")
    if len(summary.rejects) > 20:
        console.print(f"  ... and {len(summary.rejects) - 20} more (all in {summary.out}/meta/manifest.json)")
