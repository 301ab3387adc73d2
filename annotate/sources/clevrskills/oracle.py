"""Subtasks from ClevrSkills' oracle trace.

Each step of `action_trace.pickle.bz2` lists the state of every active solver, top level first.
The deepest level is the subtask being executed; a new subtask starts where its
`solver_random_id` changes (ClevrSkills' own converter merges runs of equal text instead, which
would glue two "move to the red cube" instances together). The solver's fields, and those of the
PickMove3dPlaceSolver above it, say what the subtask handles and where it goes; the words come
from prompts/clevrskills/subtask.j2.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from annotate.episode import EpisodeError, Segment
from annotate.thoughts.templates import render

MOVING_SOLVERS = frozenset({"Move3dSolver"})
PICK_PLACE_SOLVERS = frozenset({"PickMove3dPlaceSolver"})
_PLACEHOLDER = re.compile(r"\{(obj|tex|ks|pos):([^{}]*)\}")
_TRAILING_ID = re.compile(r"_\d+$")
_CAMEL = re.compile(r"(?<=[a-z0-9])(?=[A-Z])")


def object_name(name_id: str) -> str:
    """'red cube_51' -> 'red cube' (ClevrSkills names actors '<name>_<id>')."""
    return _TRAILING_ID.sub("", name_id.strip())


def resolve_placeholders(text: str, textures: dict[str, Any] | None = None) -> str:
    """Replace ClevrSkills prompt placeholders with words: {obj:red cube_51} -> 'red cube'."""
    textures = textures or {}

    def sub(m: re.Match[str]) -> str:
        kind, value = m.group(1), m.group(2).strip()
        if kind == "obj":
            return object_name(value)
        if kind == "tex":
            tex = textures.get(value)
            return str(tex[0]) if isinstance(tex, (list, tuple)) and tex else object_name(value)
        if kind == "ks":
            return value.replace("_", " ")
        return "the position " + value  # pos:

    return _PLACEHOLDER.sub(sub, text)


def _actor(state: dict[str, Any], key: str) -> str | None:
    """An actor field stored as (name, id) -> its name."""
    value = state.get(key)
    if isinstance(value, (tuple, list)) and value and isinstance(value[0], str):
        return object_name(resolve_placeholders(value[0]))
    if isinstance(value, str):
        return resolve_placeholders(value)
    return None


def _pose_name(state: dict[str, Any]) -> str | None:
    name = state.get("target_pose_name")
    return resolve_placeholders(name) if isinstance(name, str) and name else None


def _area(pmp: dict[str, Any]) -> tuple[str | None, str | None]:
    """A next-to target's side ('left of') and object, from the PickMove3dPlaceSolver state."""
    desc = pmp.get("area_description")
    area_actor = _actor(pmp, "area_actor")
    if isinstance(desc, str) and desc and area_actor:
        return desc, area_actor
    return None, None


def _destination(pmp: dict[str, Any] | None) -> str | None:
    """Where the pick-and-place is going: 'blue cylinder' or 'area left of the blue cylinder'."""
    if pmp is None:
        return None
    side, area_actor = _area(pmp)
    if side:
        return f"area {side} the {area_actor}"
    return _actor(pmp, "target_actor") or _pose_name(pmp)


def describe(levels: list[dict[str, Any]]) -> Segment:
    """The subtask of one step's solver stack (start/stop are filled in by the caller)."""
    state = levels[-1]
    solver = str(state["solver_class"])
    pmp = next((s for s in reversed(levels[:-1]) if s.get("solver_class") in PICK_PLACE_SOLVERS), None)
    ctx: dict[str, Any] = {"actor": None, "target": None, "area": None, "area_actor": None, "solver_words": ""}
    held = [object_name(a[0]) for a in state.get("grasped_actors") or () if isinstance(a, (tuple, list)) and a]

    if solver == "Move3dSolver":
        carrying = bool(held) or bool(state.get("vacuum"))
        if carrying:
            kind = "carry"
            ctx["actor"] = held[0] if held else (_actor(pmp, "actor") if pmp else None) or "object"
            ctx["target"] = _destination(pmp) or _pose_name(state) or "target"
        else:
            kind = "move"
            ctx["target"] = _pose_name(state) or (_actor(pmp, "actor") if pmp else None) or "target"
    elif solver == "PickSolver":
        kind = "pick"
        ctx["actor"] = _actor(state, "actor") or "object"
    elif solver in ("PlaceSolver", "PlaceOnActorSolver"):
        kind = "place"
        ctx["actor"] = _actor(state, "actor") or "object"
        side, area_actor = _area(pmp) if pmp else (None, None)
        if side:
            ctx["area"], ctx["area_actor"] = side, area_actor
        ctx["target"] = _actor(state, "target_actor") or _pose_name(state) or _destination(pmp) or "target"
    elif solver in PICK_PLACE_SOLVERS:
        kind = "release"  # the pick-and-place solver itself acts only to hold / let go at the end
        ctx["actor"] = _actor(state, "actor") or "object"
    elif solver == "Solver":
        kind = "done"  # the top-level solver acts alone once every predicate holds
    else:
        kind = "other"
        ctx["solver_words"] = _CAMEL.sub(" ", solver.removesuffix("Solver")).lower() or "act"
        ctx["actor"] = _actor(state, "actor")

    text = render("clevrskills/subtask.j2", kind=kind, **ctx)
    objects = tuple(x for x in (ctx["actor"], ctx["area_actor"] or (_actor(pmp, "target_actor") if pmp else None)) if x)
    target = ctx["target"] if kind != "place" or not ctx["area"] else f"area {ctx['area']} the {ctx['area_actor']}"
    return Segment(start=0, stop=1, kind=kind, text=text, moving=solver in MOVING_SOLVERS, label=solver,
                   objects=objects, target=target)


def oracle_segments(trace: list[list[dict[str, Any]]], file: str | Path = "action_trace.pickle.bz2") -> list[Segment]:
    """Tile the episode into subtasks: a new one wherever the deepest solver_random_id changes."""
    ids = np.array([int(levels[-1]["solver_random_id"]) for levels in trace], dtype=np.int64)
    classes = [levels[-1]["solver_class"] for levels in trace]
    change = np.flatnonzero((ids[1:] != ids[:-1]) | (np.array(classes[1:], dtype=object) != np.array(classes[:-1], dtype=object))) + 1
    starts = np.concatenate([[0], change])
    stops = np.concatenate([change, [len(trace)]])
    segments = []
    for start, stop in zip(starts.tolist(), stops.tolist()):
        try:
            seg = describe(trace[start])
        except (TypeError, KeyError, ValueError) as exc:
            raise EpisodeError(file, f"step {start}: cannot read the solver state ({exc})") from None
        segments.append(Segment(start=start, stop=stop, kind=seg.kind, text=seg.text, moving=seg.moving,
                                label=seg.label, objects=seg.objects, target=seg.target))
    return segments
