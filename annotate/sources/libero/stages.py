"""Plan every selected LIBERO episode with the LLM before the labelling pass.

Why a pass of its own: each episode needs two dependent LLM calls, so planning one episode at a
time inside each worker would keep at most `--workers` requests in flight, whatever
`--llm-concurrency` says. This pass replays every episode without rendering (projected boxes, no
frames: the planning input needs only the end-effector path, the gripper and the object
distances, which are the same either way), then asks for all plans together through
`LLMPlanner.plan_many`, which keeps `--llm-concurrency` requests in flight and caches every
answer. The labelling pass that follows runs the same planner per episode and finds each of its
requests in the cache: 0 model calls, and the same plans.

The pass is declared as a `Stage` (`LiberoSource.stages`), so the pipeline runs it over the
episodes still pending (a resumed or complete run plans nothing again) and can spread the
replays over its workers; `plan_ahead` remains for callers outside a run.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from annotate.episode import EpisodeError, EpisodeRef
from annotate.plan.llm.planner import LLMPlanner
from annotate.plan.contract import PlanningInput
from annotate.plan.grounded import GroundedPlanner
from annotate.sources.base import Stage
from annotate.sources.libero.source import LiberoOptions, replay_episode

BATCH = 256  # episodes planned together (bounds the planning inputs held in memory)


def plan_ahead(planner: LLMPlanner, refs: Sequence[EpisodeRef], options: LiberoOptions, console: Console,
               show: bool = True) -> int:
    """Warm the planner's cache with the plans of `refs`; returns how many episodes were planned.

    Episodes that cannot be replayed are skipped here: the labelling pass rejects them with the
    same file and reason."""
    cheap = replace(options, images="none", boxes="projection")
    planned = 0
    columns = [TextColumn("[bold]plan with the LLM"), BarColumn(), MofNCompleteColumn(),
               TextColumn("{task.fields[calls]} calls, {task.fields[hits]} cached"), TimeElapsedColumn()]
    with Progress(*columns, console=console, disable=not show) as bar:
        task = bar.add_task("plan", total=len(refs), calls=0, hits=0)
        for start in range(0, len(refs), BATCH):
            inputs: list[PlanningInput] = []
            for ref in refs[start:start + BATCH]:
                try:
                    inputs.append(replay_episode(ref, cheap).planning)
                except EpisodeError:
                    pass
            planner.plan_many(inputs)
            planned += len(inputs)
            bar.update(task, advance=len(refs[start:start + BATCH]), calls=planner.stats.model_calls,
                       hits=planner.stats.cache_hits)
    return planned


def stages(options: LiberoOptions) -> tuple[Stage, ...]:
    """The LLM plan-ahead pass when the planner is an LLM; nothing for the grounded planner (it
    plans inside each episode's labelling at no cost)."""
    if not isinstance(options.planner, LLMPlanner):
        return ()
    # The replay needs no planner: the grounded one keeps the context small and picklable for workers.
    cheap = replace(options, images="none", boxes="projection", planner=GroundedPlanner())
    return (Stage("plan with the LLM", plan_input, cheap, options.planner.plan_many),)


def plan_input(ref: EpisodeRef, cheap: LiberoOptions) -> PlanningInput | None:
    """One episode's planning input from a render-free replay; None when it cannot be replayed
    (its labelling rejects it with the file and the reason)."""
    try:
        return replay_episode(ref, cheap).planning
    except EpisodeError:
        return None
