"""The planning contract of the LIBERO path: what a planner is given and what it returns.

Two planners honour it: the grounded planner (BDDL goal predicates + gripper events + object
proximity; no model) and the LLM planner (the paper's two prompts to Gemma-2 or any served
model), which falls back to the grounded one when the model's answers do not validate. The
LIBERO source only ever calls `Planner.plan`, so either can label an episode.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol


@dataclass(frozen=True)
class StepEntry:
    """One timestep as the paper's step-to-subtask prompt lists it."""

    step: int
    motion: str  # the motion primitive executed, e.g. "move forward down", "close gripper"
    nearest_object: str  # the object closest to the gripper, e.g. "akita_black_bowl_1"


@dataclass(frozen=True)
class PlanningInput:
    """Everything a planner may use about one episode."""

    instruction: str  # the task's language instruction
    objects: list[str]  # scene objects, named as in the paper (akita_black_bowl_1, plate_1, ...)
    steps: list[StepEntry]  # one per timestep of the episode
    goal: list[tuple[str, ...]]  # BDDL goal predicates, e.g. ("On", "akita_black_bowl_1", "plate_1")
    gripper_events: list[tuple[int, str]] = field(default_factory=list)  # (step, "close" | "open")
    # Added for the grounded planner (the LLM planner may ignore them); all per timestep.
    # [start, stop) the fingers close / open at each grasp / release of labels.gripper's detector
    gripper_spans: list[tuple[int, int, str]] = field(default_factory=list)
    ee_positions: list[tuple[float, float, float]] = field(default_factory=list)  # gripper position, world frame, metres
    distances: dict[str, list[float]] = field(default_factory=dict)  # gripper -> each object and object part, metres
    bddl: str = ""  # the task's BDDL text (object categories and regions, for wording)


@dataclass(frozen=True)
class Plan:
    """Subtasks in order and the step at which each begins.

    Invariants (checked by whoever builds a Plan): len(subtasks) == len(starts) ==
    len(reasoning) >= 1, starts[0] == 0, starts strictly increasing and < the episode length.
    """

    subtasks: list[str]
    starts: list[int]
    reasoning: list[str]  # the SUBTASK REASONING sentence of each subtask
    source: str  # "grounded" or "llm"
    provenance: dict[str, Any] = field(default_factory=dict)  # model id, backend, prompt hash, attempts, fallback reason
    kinds: list[str] = field(default_factory=list)  # optional: move | pick | carry | place | release | push | turn per subtask


class Planner(Protocol):
    def plan(self, inp: PlanningInput) -> Plan: ...
