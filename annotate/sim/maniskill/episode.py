"""One generated demo: reset the scene from a plan, let the oracle act, record, judge.

The loop per control step is: the oracle reads the scene and returns an action (its solver chain
is copied into the trace), the suction cup applies the action's vacuum part, ManiSkill applies
the arm part and steps the physics, the recorder writes the new observation and the task's
predicates say whether the task is solved. The episode ends once success has held for a few
steps (ClevrSkills also runs on for a few "done" steps) or at the step limit, which counts as a
failure; failures are returned without an episode, so they can never be written as demos.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from annotate.progress import report
import sapien

from annotate import __version__
from annotate.sim.maniskill import agent as robot
from annotate.sim.maniskill.predicates import TaskChecks
from annotate.sim.maniskill.recorder import Recorder
from annotate.sim.maniskill.scene import CONTROL_FREQ, SIM_FREQ, HytClevrSkillsEnv, object_ids
from annotate.sim.maniskill.solvers import Ctx, Solver
from annotate.sim.maniskill.suction import HOLD_GAP, SuctionCup
from annotate.sim.maniskill.tasks import TaskPlan
from annotate.sim.maniskill.world import World
from annotate.formats.clevrskills import NativeEpisode

SETTLE_STEPS = 3  # success must hold this many consecutive steps
STEPS_PER_GOAL = 160
BASE_STEPS = 60


@dataclass(frozen=True)
class EpisodeConfig:
    images: bool = True
    image_size: int = 256
    max_steps: int | None = None  # default: BASE_STEPS + STEPS_PER_GOAL per pick-and-place


@dataclass
class EpisodeOutcome:
    plan: TaskPlan
    success: bool
    steps: int
    seconds: float
    reason: str = ""
    placement_error_cm: list[float] = field(default_factory=list)
    episode: NativeEpisode | None = None
    # (start, stop, solver class) of each run of steps one solver instance acted in, from the
    # oracle itself (not from the trace): what annotation must recover from the written trace
    solver_runs: list[tuple[int, int, str]] = field(default_factory=list)


def _start_held(world: World, cup: SuctionCup, k: int) -> None:
    """ClevrSkills' spawn_at_gripper: put object k right under the tip and switch suction on."""
    tip = world.ee_pose()[:3]
    half = world.shapes[k].half_height
    world.entities[k].set_pose(sapien.Pose([tip[0], tip[1], tip[2] - HOLD_GAP - half], world.pose(k)[3:]))
    cup.on = True
    cup.attach(k)


def run_episode(env: HytClevrSkillsEnv, plan: TaskPlan, config: EpisodeConfig) -> EpisodeOutcome:
    start = time.perf_counter()
    obs, _ = env.reset(seed=plan.seed, options={"reconfigure": True, "plan": plan})
    world = World(env)
    cup = SuctionCup(world)
    if plan.start_held:
        _start_held(world, cup, plan.goals[0][0])
        obs = env.get_obs() if config.images else obs
    ids = object_ids(env)
    prompts = plan.prompts(ids)
    checks = TaskChecks(world, cup, plan)
    ctx = Ctx(world=world, cup=cup, checks=checks, plan=plan, ids=ids, prompts=prompts,
              rng=np.random.default_rng(np.random.SeedSequence([plan.seed, 7919])))
    solver = Solver(ctx)
    names = [f"{o.name}_{i}" for o, i in zip(plan.objects, ids)]
    rec = Recorder(world, cup, names, config.images, config.image_size)
    rec.observe(obs)
    max_steps = config.max_steps or BASE_STEPS + STEPS_PER_GOAL * len(plan.goals)
    streak = 0
    for t in range(max_steps):
        report(t, max_steps)  # of the step budget: an episode that solves early jumps to the end
        ctx.step_index = t
        action = solver.step()
        rec.act(action, solver.chain(), solver.labels())
        cup.command(bool(action[6] > 0))
        world.remember()
        obs, *_ = env.step(action[:6].astype(np.float32))
        world.refresh()
        rec.observe(obs)
        ok = checks.success()
        rec.outcome(ok, checks.progress())
        streak = streak + 1 if ok else 0
        if streak >= SETTLE_STEPS:
            break
    report(max_steps, max_steps)
    seconds = time.perf_counter() - start
    errors = checks.placement_errors_cm()
    starts = [s for s, _ in ctx.emissions] + [rec.num_steps]
    runs = [(a, b, cls) for (a, cls), b in zip(ctx.emissions, starts[1:])]
    if streak < SETTLE_STEPS:
        done = sum(checks.goal_done(i) for i in range(len(plan.goals)))
        reason = f"not solved within {max_steps} steps ({done}/{len(plan.goals)} sub-goals hold at the end)"
        return EpisodeOutcome(plan, False, rec.num_steps, seconds, reason, errors, solver_runs=runs)
    textures = {n: [o.color, [round(c, 4) for c in o.rgb]] for n, o in zip(names, plan.objects)}
    info = {"prompts": prompts, "textual_description": prompts[0], "textures": textures}
    ep_info = _ep_info(plan, config, rec.num_steps, errors)
    return EpisodeOutcome(plan, True, rec.num_steps, seconds, "", errors, rec.episode(info, ep_info), runs)


def _ep_info(plan: TaskPlan, config: EpisodeConfig, steps: int, errors: list[float]) -> dict[str, Any]:
    return {
        "episode_id": plan.seed,
        "episode_seed": plan.seed,
        "reset_kwargs": {"seed": plan.seed, "options": {"reconfigure": True}},
        "control_mode": robot.CONTROL_MODE,
        "elapsed_steps": steps,
        "info": {"success": True, "elapsed_steps": steps, "placement_error_cm": [round(e, 4) for e in errors]},
        "generator": {
            "tool": f"hyt-annotate {__version__}", "command": "annotate clevrskills generate",
            "task": plan.group, "num_objects": plan.num_objects, "start_held": plan.start_held,
            "robot": robot.UID, "suction": "SAPIEN drive, all limits locked, tool tip to object top",
            "sim_backend": "physx_cpu", "sim_freq": SIM_FREQ, "control_freq": CONTROL_FREQ,
            "images": config.image_size if config.images else None,
        },
    }
