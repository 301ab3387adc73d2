"""What every `annotate` sub-command shares: the console, usage errors, defaults, and the one
body of every source's annotate command (`annotate_command`), so a source's command declares only
its own options."""

from __future__ import annotations

import errno
import math
import os
import re
import shlex
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import partial
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Optional

import typer
from annotate.redact import redact_argv
from annotate.safe_console import SafeConsole

if TYPE_CHECKING:
    from annotate.episode import EpisodeRef
    from annotate.pipeline import OutputError, RunSummary
    from annotate.sources.base import Listing, SourceSpec, Stage
    from annotate.subset import Strata

console = SafeConsole(stderr=True)  # control codes escaped, URLs redacted


# Options every source command takes, declared once (defaults stay at each parameter, as Typer wants).
SubsetSeed = Annotated[int, typer.Option("--subset-seed", help="Seed of the --demos subset (which N are taken).")]
# `--seed` meant four things across the commands (subset, generate's episode seed, LIBERO's initial
# state, the training seed); on the annotate commands it is now --subset-seed, the old name hidden.
OldSubsetSeed = Annotated[Optional[int], typer.Option("--seed", hidden=True, help="Old name of --subset-seed.")]
AxisCm = Annotated[float, typer.Option("--axis-cm", help="An axis gets a word (forward/backward, left/right, up/down) when its displacement passes this.")]
FileMb = Annotated[float, typer.Option("--file-mb", help="Start a new data file once one passes this size (LeRobot's data_files_size_in_mb).")]
Overwrite = Annotated[bool, typer.Option("--overwrite/--no-overwrite", help="Replace a dataset already in --out.")]
Quiet = Annotated[bool, typer.Option("--quiet/--no-quiet", help="No progress bar.")]
MaxWorkerMb = Annotated[int, typer.Option(
    "--max-worker-mb",
    help="Memory limit of each worker process (heap, MiB; 0: none). An episode that needs more is rejected "
         "alone, the rest annotated. Applies with --workers 2 or more.")]
MIN_WORKER_MB = 256
OUT_URI_HELP = ("A folder, or shared storage as a URI: s3://bucket/prefix, gs://bucket/prefix, file:///path "
                "(credentials and endpoint as pyarrow finds them: AWS_* variables, ~/.aws, "
                "?endpoint_override=host:port in the URI).")


def out_location(out: str | None, default: Path) -> Path | str:
    """--out as the pipeline takes it: a URI as typed, a folder resolved (default when left out)."""
    from annotate.shards.store import is_uri

    if out is not None and is_uri(out):
        return out
    return (Path(out) if out is not None else default).resolve()


def local_out(flag: str, out: Path) -> None:
    """A usage error for a URI given where only a local folder works (Path() folds s3:// to s3:/)."""
    if re.match(r"^[A-Za-z][A-Za-z0-9+.-]*:/", str(out)):
        fail(f"{flag} {out}: this command writes to a local folder only; write locally, then annotate "
             "it with --out s3://... (or copy the folder up)")


class ExecutorKind(str, Enum):
    local = "local"
    ray = "ray"


ExecutorOpt = Annotated[ExecutorKind, typer.Option(
    "--executor",
    help="Where episodes run. local: a process pool on this machine; ray: Ray tasks, embedded with --workers "
         "CPUs or on the cluster at --ray-address (pip install \"hyt-annotate[ray]\"). The output is identical.")]
RayAddress = Annotated[Optional[str], typer.Option(
    "--ray-address",
    help="A running Ray cluster to use with --executor ray: auto (the one `ray start` left on this machine) or "
         "host:port. Input and --out must be at the same path on every node.")]
MaxRetries = Annotated[int, typer.Option(
    "--max-retries",
    help="Retries of an episode whose worker process died (out of memory, killed); after them it is rejected "
         "with the reason and the rest annotated.")]
EpisodeTimeout = Annotated[float, typer.Option(
    "--episode-timeout",
    help="Seconds one episode (or generate attempt) may run; one that takes longer (a parser or simulator that "
         "hangs) is rejected alone, naming the limit, and the rest annotated. 0: no limit.")]


class Images(str, Enum):
    jpeg = "jpeg"
    none = "none"


def default_workers() -> int:
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, min(8, cpus))


def no_options_before_subcommand(ctx: typer.Context) -> None:
    """`annotate clevrskills --out x generate`: --out is the annotate command's option there, and
    generate never sees it. Say so instead of running generate without it."""
    given = [p for p in ctx.command.params  # by name: Typer carries its own copy of click's enum
             if p.name and getattr(ctx.get_parameter_source(p.name), "name", "DEFAULT") not in ("DEFAULT", "DEFAULT_MAP")]
    if given:
        names = ", ".join(p.opts[0] for p in given)
        fail(f"{names} given before '{ctx.invoked_subcommand}' belong(s) to `annotate {ctx.info_name}`, not to "
             f"`{ctx.invoked_subcommand}`; put the options after it: annotate {ctx.info_name} {ctx.invoked_subcommand} "
             f"{names.split(',')[0]} ...")


def fail(message: str, code: int = 2) -> None:
    """Print a usage error (what is wrong and what to do) and exit with status 2."""
    console.print(f"[bold red]error:[/] {message}")
    if code == EXIT_INTERRUPTED:
        from annotate import interrupt

        interrupt.mark_reported()
    raise typer.Exit(code)


def check_number(flag: str, value: float | None, *, minimum: float = 0.0, strict: bool = True) -> None:
    """A usage error unless `value` is a finite number above `minimum` (or at least it, not strict).
    NaN must never pass: it compares false both ways and would be written into the metadata."""
    if value is None:
        return
    ok = math.isfinite(value) and (value > minimum if strict else value >= minimum)
    if not ok:
        bound = f"{'greater than' if strict else 'at least'} {minimum:g}"
        fail(f"{flag} must be a finite number {bound}, got {value}")


def check_run_options(workers: int, file_mb: float, demos: int | None = None, **thresholds: float | None) -> None:
    """The options every source command takes, checked before anything is listed or written;
    `thresholds` maps a flag ('--axis-cm') to a value that must be a positive finite number."""
    if workers < 1:
        fail(f"--workers must be at least 1, got {workers}")
    if demos is not None and demos < 1:
        fail(f"--demos must be at least 1, got {demos} (leave it out to annotate every episode)")
    check_number("--file-mb", file_mb)
    for flag, value in thresholds.items():
        check_number(flag, value)


@contextmanager
def listing_interruptible(input_path: Path) -> Iterator[None]:
    """Ctrl-C while the input is being listed: nothing was written yet, say so (exit 130)."""
    try:
        yield
    except KeyboardInterrupt:
        fail(f"interrupted while listing {input_path}; nothing was written", EXIT_INTERRUPTED)


def no_episodes(input_path: Path, what: str, listing_rejects: list[dict[str, str]]) -> None:
    """Fail because the input holds no usable episode, showing the first listing reject."""
    example = (f" ({len(listing_rejects)} rejected, e.g. {listing_rejects[0]['file']}: {listing_rejects[0]['reason']})"
               if listing_rejects else "")
    fail(f"no usable {what} under {input_path}{example}")


def utf8_only(refs: list[EpisodeRef], rejects: list[dict[str, str]]) -> tuple[list[EpisodeRef], list[dict[str, str]]]:
    """The refs whose key and path are UTF-8, the others as listing rejects naming them (their
    bytes shown as \\xNN): a name that is not text could go into no manifest, staging file or
    Parquet column, so it costs its episode, not the run. Rejects are made printable the same way."""
    from annotate.safe_io import is_utf8, shown

    keep, bad = [], []
    for ref in refs:
        if is_utf8(ref.key) and is_utf8(ref.path):
            keep.append(ref)
        else:
            bad.append({"episode": shown(ref.key), "file": shown(ref.path),
                        "reason": "its name is not UTF-8 text (the bytes that are not are shown as \\xNN); "
                                  "rename it to UTF-8 to annotate it"})
    clean = [{k: shown(v) if isinstance(v, str) else v for k, v in r.items()} for r in rejects]
    return keep, clean + bad


def select_or_fail(refs: list[EpisodeRef], demos: int | None, seed: int, input_path: Path,
                   strata: Strata | None = None) -> list[EpisodeRef]:
    """The --demos subset (stratified by the source's strata), or a usage error saying how many
    episodes the input holds."""
    from annotate.subset import Strata, SubsetTooLarge, select

    try:
        return select(refs, demos, seed, strata or Strata())
    except SubsetTooLarge as exc:
        fail(f"{exc} under {input_path}; to take them all, leave --demos out (or give --demos {len(refs)})")
        raise  # unreachable: fail() exits


def check_executor(executor: ExecutorKind | str, ray_address: str | None, max_retries: int,
                   episode_timeout: float | None = None) -> None:
    """--executor, --ray-address, --max-retries and --episode-timeout, checked before anything is
    listed or written."""
    if episode_timeout is not None:
        check_number("--episode-timeout", episode_timeout, strict=False)
    kind = getattr(executor, "value", executor)
    if ray_address is not None and kind != "ray":
        fail("--ray-address needs --executor ray (it names the Ray cluster to run on)")
    if ray_address is not None and not ray_address.strip():
        fail("--ray-address is empty; give auto or host:port, or leave it out for an embedded Ray")
    if max_retries < 0:
        fail(f"--max-retries must be 0 or more, got {max_retries}")
    if kind == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            fail('--executor ray needs Ray, which is not installed: pip install "hyt-annotate[ray]"')


def open_executor(executor: ExecutorKind | str, workers: int, ray_address: str | None, max_retries: int,
                  max_worker_mb: int | None, preload: tuple[str, ...] = (),
                  episode_timeout: float | None = None):  # type: ignore[no-untyped-def]
    """The executor the options ask for (a usage error, exit 2, for bad ones); not opened yet.
    `episode_timeout` None: the default limit (DEFAULT_EPISODE_TIMEOUT); 0: none."""
    from annotate.executors.base import DEFAULT_EPISODE_TIMEOUT
    from annotate.executors.factory import make_executor

    check_executor(executor, ray_address, max_retries, episode_timeout)
    return make_executor(getattr(executor, "value", executor), workers, ray_address=ray_address,
                         max_retries=max_retries, max_worker_mb=max_worker_mb, preload=preload,
                         episode_timeout=DEFAULT_EPISODE_TIMEOUT if episode_timeout is None else episode_timeout or None)


def run_or_fail(spec: SourceSpec, selected: list[EpisodeRef], *, refs: list[EpisodeRef],
                listing_rejects: list[dict[str, str]], input_path: Path, out_path: Path | str, demos: int | None,
                seed: int, workers: int, file_mb: float, overwrite: bool, quiet: bool,
                max_worker_mb: int, stages: tuple[Stage, ...] = (), executor: ExecutorKind | str = "local",
                ray_address: str | None = None, max_retries: int = 1, opened: Any = None,
                episode_timeout: float | None = None) -> RunSummary:
    """Run the pipeline for a source command, print the summary, and return it (usage errors exit 2).
    `opened`: an executor the command already opened (before listing), used instead of a new one."""
    from annotate.executors.base import ExecutorUnavailable
    from annotate.pipeline import Interrupted, OutputError, UsageError, WriteFailed, print_summary, run

    check_run_options(workers, file_mb)
    if max_worker_mb and max_worker_mb < MIN_WORKER_MB:
        fail(f"--max-worker-mb {max_worker_mb} is too small for a worker to start; give at least {MIN_WORKER_MB}, or 0 for no limit")
    ex = opened or open_executor(executor, workers, ray_address, max_retries, max_worker_mb or None,
                                 preload=(spec.annotate.__module__,), episode_timeout=episode_timeout)
    try:
        summary = run(
            spec, selected, out_path, workers=workers, listed=len(refs) + len(listing_rejects),
            listing_rejects=listing_rejects, selection={"demos": demos, "seed": seed}, input_path=input_path,
            command=shlex.join(["annotate", *redact_argv(sys.argv[1:])]), file_mb=file_mb, overwrite=overwrite,
            max_worker_mb=max_worker_mb or None, console=console, progress=not quiet, stages=tuple(stages),
            executor=ex,
        )
    except ExecutorUnavailable as exc:
        fail(str(exc))
        raise
    except UsageError as exc:
        fail(str(exc))
        raise  # unreachable: fail() exits
    except Interrupted as exc:
        fail(str(exc), EXIT_INTERRUPTED)
        raise
    except WriteFailed as exc:
        fail(str(exc), 1)
        raise
    except OutputError as exc:
        output_failed(exc)
        raise
    print_summary(summary, console)
    return summary


def annotate_command(name: str, *, input_path: Path, out_path: Path | str, settings: dict[str, Any], demos: int | None,
                     seed: int, workers: int, file_mb: float, overwrite: bool, quiet: bool, max_worker_mb: int,
                     executor: ExecutorKind | str = "local", ray_address: str | None = None, max_retries: int = 1,
                     on_options: Callable[[Any, Listing], None] | None = None,
                     episode_timeout: float | None = None) -> RunSummary:
    """The body every source command shares: list -> select (the source's strata) -> options ->
    the source's stages and the run -> the summary. `settings` are the source's own options, as its
    `make_options` reads them; `on_options` prints source notes once the options are known.
    Usage errors exit 2 with what to do; returns the summary (its exit_code: 0, or 3 with rejects)."""
    from annotate.executors.base import ExecutorUnavailable
    from annotate.sources import get_source

    check_run_options(workers, file_mb, demos)
    check_executor(executor, ray_address, max_retries, episode_timeout)
    if max_worker_mb and max_worker_mb < MIN_WORKER_MB:
        fail(f"--max-worker-mb {max_worker_mb} is too small for a worker to start; give at least {MIN_WORKER_MB}, or 0 for no limit")
    try:
        source = get_source(name)
    except (ValueError, ImportError) as exc:
        fail(str(exc))
        raise  # unreachable: fail() exits
    # Started before listing: a cluster that cannot be reached fails before a long listing, and the
    # workers start and import while the input is listed.
    ex = open_executor(executor, workers, ray_address, max_retries, max_worker_mb or None,
                       preload=(type(source).__module__,), episode_timeout=episode_timeout)
    try:
        with ex:  # closed by the run when it gets that far, else here (closing twice is a no-op)
            return _annotate_listed(source, ex, input_path=input_path, out_path=out_path, settings=settings,
                                    demos=demos, seed=seed, workers=workers, file_mb=file_mb, overwrite=overwrite,
                                    quiet=quiet, max_worker_mb=max_worker_mb, executor=executor,
                                    ray_address=ray_address, max_retries=max_retries, on_options=on_options)
    except ExecutorUnavailable as exc:  # from opening it (run_or_fail reports the run's own)
        fail(str(exc))
        raise


def _annotate_listed(source: Any, ex: Any, *, input_path: Path, out_path: Path, settings: dict[str, Any],
                     demos: int | None, seed: int, workers: int, file_mb: float, overwrite: bool, quiet: bool,
                     max_worker_mb: int, executor: ExecutorKind | str, ray_address: str | None, max_retries: int,
                     on_options: Callable[[Any, Listing], None] | None) -> RunSummary:
    """annotate_command's body once the executor is open."""
    from annotate.executors.base import map_in_order

    try:
        with listing_interruptible(input_path):
            listing = source.list_episodes(input_path, settings, map_items=executor_map(ex))
    except (ValueError, FileNotFoundError, ImportError) as exc:
        fail(str(exc))
        raise  # unreachable: fail() exits
    listing.refs, listing.rejects = utf8_only(listing.refs, listing.rejects)
    if not listing.refs:
        no_episodes(input_path, listing.found, listing.rejects)
    selected = select_or_fail(listing.refs, demos, seed, input_path, source.strata)
    listing.scan = partial(map_in_order, ex)  # per-episode reads of make_options under the workers' limits
    try:
        with listing_interruptible(input_path):  # options may read the input (teleop's gripper)
            options = source.make_options(listing, selected, settings)
    except ValueError as exc:
        fail(f"{input_path}: {exc}")
        raise
    if on_options is not None:
        on_options(options, listing)
    summary = run_or_fail(source.spec(options), selected, refs=listing.refs, listing_rejects=listing.rejects,
                          input_path=input_path, out_path=out_path, demos=demos, seed=seed, workers=workers,
                          file_mb=file_mb, overwrite=overwrite, quiet=quiet, max_worker_mb=max_worker_mb,
                          stages=tuple(source.stages(options)), executor=executor, ray_address=ray_address,
                          max_retries=max_retries, opened=ex)
    return summary


def executor_map(ex: Any) -> Callable[[Callable[[Any, Any], Any], Any], list[Any]]:
    """`map_items` for a source's listing: fn over the items on the opened executor, one task per
    item (a listing part is thousands of episodes), the results in item order. A part whose
    worker keeps dying is a usage error naming it (nothing is written yet). Even a single part
    goes to a worker: what it reads is the input's (a 60 MB info.json, a 400 MB HDF5 attribute),
    and only there is it under the workers' memory limit; the round trip costs ~1 ms."""
    from annotate.executors.base import WorkerDied, map_unordered

    def map_items(fn: Callable[[Any, Any], Any], items: Any) -> list[Any]:
        items = list(items)
        out: list[Any] = [None] * len(items)
        for i, result in map_unordered(ex, fn, items, ex.context(None), window=getattr(ex, "window", None)):
            if isinstance(result, WorkerDied):
                raise ValueError(f"listing {getattr(items[i], 'key', items[i])!s:.200}: {result.reason}")
            out[i] = result
        return out

    return map_items


EXIT_INTERRUPTED = 130  # 128 + SIGINT, what shells report for Ctrl-C
_DISK_FULL = (errno.ENOSPC, errno.EDQUOT)


def output_failed(exc: "OutputError") -> None:
    """Exit for an --out that cannot be written: 1 when a disk filled after episodes were staged
    (they are kept, the rerun finishes), else 2 (nothing usable was written)."""
    from annotate.shards.store import is_uri

    kept = f"{exc.staged} of {exc.total} episodes are staged in {exc.out} and kept"
    if is_uri(exc.out):
        fail(f"--out {exc.out}: {exc} - check that the bucket exists and is writable, the credentials (AWS_* "
             "variables, ~/.aws) and the endpoint (AWS_ENDPOINT_URL or ?endpoint_override= in the URI)"
             + (f"; {kept}, run the same command again to finish" if exc.staged else ""), 1 if exc.staged else 2)
    if exc.errno in _DISK_FULL:
        fail(f"{exc}: the disk is full. {kept}; free some space and run the same command again to finish",
             1 if exc.staged else 2)
    fail(f"--out {exc.out}: {exc} - choose a writable folder as --out (not read-only, not inside a file)"
         + (f"; {kept}" if exc.staged else ""))
