"""`annotate libero`: LIBERO demo files -> the paper's LIBERO CoT per step; `annotate libero generate`."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from annotate.commands.common import AxisCm, FileMb, Images, Overwrite, Quiet, SubsetSeed, check_run_options, console, default_workers, listing_interruptible, fail, no_episodes, run_or_fail, select_or_fail, MaxWorkerMb
from annotate.commands.common import ExecutorKind, ExecutorOpt, MaxRetries, RayAddress, open_executor
from annotate.executors.base import DEFAULT_MAX_RETRIES
from annotate.workers import DEFAULT_MAX_WORKER_MB
from annotate.plan.llm.cli_options import (LLM, LLMBackend, LLMCache, LLMConcurrency, LLMContextTokens, LLMMaxAttempts,
                                      LLMRetries, LLMTimeout, LLMUrl)
from annotate.sources.libero.orientation import Orientation

libero_app = typer.Typer(
    help="Annotate LIBERO demos (robomimic-style HDF5, original or OpenVLA variant) with the HyT paper's CoT.",
    rich_markup_mode="rich",
)


class Boxes(str, Enum):
    segmentation = "segmentation"
    projection = "projection"


class Variant(str, Enum):
    original = "original"
    openvla = "openvla"


@libero_app.callback(
    invoke_without_command=True,
    epilog=(
        "Examples:\n\n"
        "  annotate libero                                              # bundled data_samples/libero\n\n"
        "  annotate libero --input /data/libero_spatial --out runs/spatial --workers 4\n\n"
        "  annotate libero --input /data/libero_spatial_no_noops --suite libero_spatial --out runs/spatial_ovla\n\n"
        "  annotate libero --input demos/ --boxes projection --images none   # labels only, no render\n\n"
        "  annotate libero --input /data/libero_10 --llm gemma-2-9b --out runs/long        # local weights (vLLM on a GPU, else transformers)\n\n"
        "  annotate libero --input /data/libero_goal --llm gemma-2-9b --llm-url http://127.0.0.1:8000/v1 --llm-concurrency 32\n\n"
        "  annotate libero generate --suite libero_spatial --task 0 --demos 5 --out demos/\n\n"
        "Every stored state is replayed in the LIBERO simulator (one scene per task per worker) for the\n"
        "object boxes and gripper pixel; the plan comes from the task's BDDL goal (no --llm), or from the\n"
        "paper's two prompts to an LLM (--llm), validated, re-asked and, when an answer never validates,\n"
        "replaced by the grounded plan for that episode; answers are cached (--llm-cache), so a rerun\n"
        "asks the model nothing. Frames,\n"
        "boxes and pixels share one orientation (--image-orientation; default openvla = raw[::-1, ::-1],\n"
        "the orientation OpenVLA and ECoT use). A killed run resumes when the same command is run again."
    ),
)
def libero(
    ctx: typer.Context,
    input: Annotated[Optional[Path], typer.Option("--input", "-i", help="A LIBERO *_demo.hdf5 file or a folder searched recursively. Default: the bundled sample.")] = None,
    out: Annotated[Optional[Path], typer.Option("--out", "-o", help="Output dataset folder. Default: ./annotations/libero.")] = None,
    suite: Annotated[Optional[str], typer.Option(help="Suite of the input's tasks (libero_spatial, libero_object, libero_goal, libero_10, libero_90) for files without data attrs. Default: from the folder name, else any standard suite holding the task.")] = None,
    llm: LLM = None,
    llm_url: LLMUrl = None,
    llm_backend: LLMBackend = "auto",
    llm_concurrency: LLMConcurrency = 8,
    llm_cache: LLMCache = None,
    llm_timeout: LLMTimeout = 120.0,
    llm_retries: LLMRetries = 4,
    llm_max_attempts: LLMMaxAttempts = 3,
    llm_context_tokens: LLMContextTokens = None,
    demos: Annotated[Optional[int], typer.Option(help="Annotate a deterministic subset of N demos (equal shares per task). Default: all.")] = None,
    seed: SubsetSeed = 0,
    workers: Annotated[int, typer.Option(help="Worker processes; each builds a task's scene once (the output is identical for any number).")] = default_workers(),
    images: Annotated[Images, typer.Option(help="jpeg: store the agentview and wrist frames per step; none: labels only.")] = Images.jpeg,
    image_orientation: Annotated[Orientation, typer.Option(help="openvla: raw[::-1, ::-1] (OpenVLA / ECoT); upright: raw[::-1]; raw: as stored (upside down). Boxes and gripper pixel follow it.")] = Orientation.openvla,
    boxes: Annotated[Boxes, typer.Option(help="segmentation: tight boxes of the visible pixels (one render per step); projection: projected geom boxes, no render (faster, looser, ignores occlusion).")] = Boxes.segmentation,
    motion_horizon: Annotated[int, typer.Option(help="Steps ahead the MOVE primitive looks (ECoT uses a few steps).")] = 5,
    close_cm: Annotated[float, typer.Option(help="Under this displacement over the horizon the hand counts as still ('stop').")] = 1.0,
    axis_cm: AxisCm = 1.0,
    file_mb: FileMb = 100.0,
    overwrite: Overwrite = False,
    quiet: Quiet = False,
    max_worker_mb: MaxWorkerMb = DEFAULT_MAX_WORKER_MB,
    executor: ExecutorOpt = ExecutorKind.local,
    ray_address: RayAddress = None,
    max_retries: MaxRetries = DEFAULT_MAX_RETRIES,
) -> None:
    """Annotate LIBERO demos: simulator replay for boxes and gripper pixels, grounded plan, the paper's CoT."""
    if ctx.invoked_subcommand is not None:
        return
    from annotate.labels.motion import MotionThresholds
    from annotate.resources import resource_dir
    from annotate.sources.libero import source

    if llm is not None and llm.strip().lower() == "none":
        llm = None  # the grounded planner, as without --llm
    check_run_options(workers, file_mb, demos, **{"--close-cm": close_cm, "--axis-cm": axis_cm})
    if motion_horizon < 1:
        fail("--motion-horizon must be at least 1")
    input_path = (input or resource_dir("data_samples") / "libero").resolve()
    out_path = (out or Path("annotations") / "libero").resolve()
    try:
        thresholds = MotionThresholds(close_cm=close_cm, axis_cm=axis_cm)
        if suite is not None:
            from annotate.sources.libero.tasks import suites

            if suite not in suites():
                fail(f"--suite {suite!r} is not a LIBERO suite; known: libero_spatial, libero_object, libero_goal, libero_10, libero_90, ...")
        with listing_interruptible(input_path):
            refs, listing_rejects, sizes = source.list_episodes(input_path, suite)
    except (ValueError, FileNotFoundError, ImportError) as exc:
        fail(str(exc))
    if not refs:
        no_episodes(input_path, "LIBERO demo files (*.hdf5)", listing_rejects)
    if images is Images.jpeg and not sizes:
        fail(f"the demos under {input_path} store no obs/agentview_rgb frames; use --images none for labels only")
    image_size = int(max(sizes, key=lambda s: sizes[s])) if sizes else 128
    selected = select_or_fail(refs, demos, seed, input_path)
    try:
        objects = source.dataset_objects(selected, suite)
    except ValueError as exc:
        fail(str(exc))
    options = source.LiberoOptions(images=images.value, orientation=image_orientation, boxes=boxes.value,
                                   horizon=motion_horizon, thresholds=thresholds, image_size=image_size, suite=suite,
                                   objects=objects)
    planner = None
    if llm is not None:
        from dataclasses import replace

        from annotate.plan.llm import LLMSetupError, planner_from_options
        from annotate.plan.grounded import grounded_plan
        from annotate.sources.libero.stages import plan_ahead

        try:
            planner = planner_from_options(
                llm, fallback=grounded_plan, llm_url=llm_url, llm_backend=llm_backend, llm_concurrency=llm_concurrency,
                llm_cache=llm_cache, llm_timeout=llm_timeout, llm_retries=llm_retries,
                llm_max_attempts=llm_max_attempts, llm_context_tokens=llm_context_tokens)
        except LLMSetupError as exc:
            fail(str(exc))
        options = replace(options, planner=planner)
        if not _already_complete(out_path, source.source_spec(options), selected, demos, seed):
            plan_ahead(planner, selected, options, console, show=not quiet)
    summary = run_or_fail(source.source_spec(options), selected, refs=refs, listing_rejects=listing_rejects,
                          input_path=input_path, out_path=out_path, demos=demos, seed=seed, workers=workers,
                          file_mb=file_mb, overwrite=overwrite, quiet=quiet,
                          max_worker_mb=max_worker_mb, executor=executor, ray_address=ray_address,
                          max_retries=max_retries)
    _print_layouts(out_path)
    if planner is not None:
        st = planner.stats
        console.print(f"  LLM {planner.client.model} ({planner.client.backend}): {st.model_calls} model calls, "
                      f"{st.cache_hits} cached answers, {st.failed_calls} failed calls, "
                      f"{st.fallbacks} episodes labelled by the grounded fallback in this process "
                      f"(per-episode provenance: hyt/plan_source, hyt/llm_* in meta/episodes)")
        planner.close()
    raise typer.Exit(summary.exit_code)


def _print_layouts(out: Path) -> None:
    """Which frame layout the annotated demos were found in (from the manifest just written)."""
    from annotate.shards.dataset import read_manifest

    counts = ((read_manifest(out) or {}).get("episode_counts") or {}).get("libero_alignment")
    if counts:
        found = ", ".join(f"{n} {kind}" for kind, n in counts.items())
        console.print(f"  frame layout: {found} (obs_after_action: LIBERO's original release; "
                      f"obs_before_action: OpenVLA's files; per episode: hyt/libero_alignment)")


def _already_complete(out: Path, spec, selected, demos, seed) -> bool:
    """True when --out already holds this exact dataset (then nothing needs planning)."""
    from annotate.shards.dataset import read_manifest
    from annotate.pipeline import run_fingerprint

    manifest = read_manifest(out)
    keys = [r.key for r in selected]
    return bool(manifest and manifest.get("complete")
                and manifest.get("fingerprint") == run_fingerprint(spec, keys, {"demos": demos, "seed": seed}))


@libero_app.command(
    epilog=(
        "Examples:\n\n"
        "  annotate libero generate --suite libero_spatial --task 0 --demos 5 --out demos/\n\n"
        "  annotate libero generate --suite libero_goal --task 8 --demos 2 --variant openvla --out demos_ovla/\n\n"
        "Writes <task>_demo.hdf5 (only successful demos) and <task>_demo.phases.json (the scripted phases,\n"
        "the subtask each belongs to, and the simulator's boxes and gripper pixel per step: the ground\n"
        "truth benchmarks/bench_libero.py scores the annotation against)."
    ),
)
def generate(
    suite: Annotated[str, typer.Option(help="LIBERO suite, e.g. libero_spatial, libero_goal.")],
    task: Annotated[int, typer.Option(help="Task index within the suite (LIBERO's benchmark order).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for <task>_demo.hdf5 and its phases file.")],
    demos: Annotated[int, typer.Option(help="Successful demos to write.")] = 1,
    variant: Annotated[Variant, typer.Option(help="original: as LIBERO's create_dataset.py (128 px, data attrs, obs after each action, first 5 steps dropped); openvla: 256 px, obs before each action, no-op steps removed, no attrs.")] = Variant.original,
    image_size: Annotated[Optional[int], typer.Option(help="Frame side in pixels. Default: 128 original, 256 openvla.")] = None,
    first_init: Annotated[int, typer.Option(help="First of the task's benchmark initial states to start from.")] = 0,
    max_attempts: Annotated[Optional[int], typer.Option(help="Initial states to try at most. Default: 3 x --demos.")] = None,
    executor: ExecutorOpt = ExecutorKind.local,
    ray_address: RayAddress = None,
    max_retries: MaxRetries = DEFAULT_MAX_RETRIES,
) -> None:
    """Scripted waypoint demos of a LIBERO task, in LIBERO's own HDF5 format."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from annotate.sim.libero.generate import GenerateOptions
    from annotate.sim.libero.generate import generate as run_generate
    from annotate.executors.base import ExecutorUnavailable
    from annotate.sim.libero.policy import ScriptError

    if demos < 1:
        fail("--demos must be at least 1")
    if image_size is not None and image_size < 16:
        fail("--image-size must be at least 16")
    options = GenerateOptions(suite=suite, task=task, demos=demos, out=out, variant=variant.value,
                              image_size=image_size, max_attempts=max_attempts, first_init=first_init)
    columns = [TextColumn("[bold]generate"), BarColumn(), MofNCompleteColumn(), TextColumn("attempts {task.fields[attempts]}"),
               TimeElapsedColumn()]
    ex = open_executor(executor, 1, ray_address, max_retries, None)
    try:
        with ex, Progress(*columns, console=console) as bar:
            job = bar.add_task("generate", total=demos, attempts=0)
            if ex.kind == "local":
                report = run_generate(options, lambda attempts, kept, ok: bar.update(job, completed=kept, attempts=attempts))
            else:  # one task; a Ray worker's cwd is not ours, so the folder goes absolute
                from dataclasses import replace

                from annotate.executors.base import run_one
                from annotate.sim.libero.generate import generate_task

                report = run_one(ex, generate_task, replace(options, out=out.resolve()))
    except (ValueError, ScriptError, ExecutorUnavailable) as exc:
        fail(str(exc))
    if report.kept == 0:
        console.print(f"[bold red]error:[/] no attempt succeeded ({report.attempts} tried, initial states {report.failed_inits}); nothing written")
        raise typer.Exit(3)
    console.print(f"wrote {report.kept} demo(s) to {report.file}\n  phases and simulator truth: {report.phases_file}\n"
                  f"  {report.attempts} attempt(s), {len(report.failed_inits)} failed, {report.steps} steps, {report.seconds:.0f} s")
    raise typer.Exit(0 if report.kept == demos else 3)
