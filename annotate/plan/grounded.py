"""The grounded planner: a plan from the task's BDDL goal, segmented by what the gripper did.

No model is involved. Each goal predicate becomes its fixed subtasks (phrasing.subtasks_for),
and each is tied to the episode by evidence the simulator gives:

- a grasp cycle (the fingers close, later open) whose grasped object is the predicate's
  object: On/In(A, B), handle-grasped Open/Close, a knob gripped to be turned. The object
  grasped is the one nearest the fingers once they have closed. The cycles are the gripper
  events of labels/gripper.py (the detector teleop uses), each given as the steps over which
  the fingers close and open (`PlanningInput.gripper_spans`).
- for contact goals without a grasp (pushing a drawer, turning a knob): the first step the
  gripper touches the part the predicate names (wooden_cabinet_1_cabinet_middle,
  flat_stove_1_button).

Inside a predicate, a subtask that ends at a grasp or a release begins on the FINAL APPROACH to
that point: the approach axis is the direction from the last position at least 8 cm away to
the point, and the subtask starts once the gripper stays within 1 cm of that axis (for a
top-down grasp: once it is above the grasp point and only descends). A final approach shorter
than 8 cm reads as starting where the hand came within 1 cm of its line. The two distances
were chosen on the scripted demos (benchmarks/bench_libero.py), which favours those demos. A grasp-carrying subtask
begins when the fingers have stopped closing, or earlier if the hand already moves off. Predicates are ordered by when their evidence
happens, so "put both ... in the basket" follows the order the demo chose.

The same function checks an LLM's plan later: it is what the LLM layer falls back to.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from annotate.plan import phrasing
from annotate.formats.bddl import BDDLError, Task, parse_task, resolve_region
from annotate.plan.contract import Plan, PlanningInput
from annotate.thoughts.templates import render, template_hash

FAR = 0.08  # metres: the approach axis is taken from the last position at least this far away
AXIS_RADIUS = 0.01  # metres: within this of the approach axis the gripper is on its final approach
CONTACT = 0.01  # metres: the gripper touches a part when its distance to it is under this
ONSET = 0.004  # metres per step: the hand moves off with what it holds once it goes this fast


@dataclass(frozen=True)
class Cycle:
    """The fingers close over [close_start, close_stop) and open again from open_start."""

    close_start: int
    close_stop: int
    open_start: int  # == T when the object is still held at the end
    open_stop: int
    obj: str


def _task(inp: PlanningInput) -> Task:
    if inp.bddl:
        return parse_task(inp.bddl)
    # No BDDL: a task that knows only the names (words come from the names themselves).
    return Task("", inp.instruction, {n: n.rsplit("_", 1)[0] if n.rsplit("_", 1)[-1].isdigit() else n for n in inp.objects},
                {}, {}, list(inp.goal))


def grasp_cycles(inp: PlanningInput, num_steps: int) -> list[Cycle]:
    """Close spans paired with the open span that follows, with the object grasped."""
    spans = sorted(inp.gripper_spans, key=lambda s: s[0])
    objects = [o for o in inp.objects if o in inp.distances]
    cycles: list[Cycle] = []
    for i, (start, stop, kind) in enumerate(spans):
        if kind != "close":
            continue
        nxt = next(((s, e) for s, e, k in spans[i + 1:] if k == "open"), (num_steps, num_steps))
        at = min(stop, num_steps - 1)
        obj = min(objects, key=lambda o: inp.distances[o][at]) if objects else ""
        cycles.append(Cycle(start, stop, nxt[0], nxt[1], obj))
    return cycles


def final_approach(ee: np.ndarray, point: np.ndarray, lo: int, hi: int) -> int:
    """First step in [lo, hi] from which the gripper stays on its final approach to `point`."""
    if hi <= lo:
        return lo
    seg = ee[lo:hi + 1]
    rel = seg - point
    dist = np.linalg.norm(rel, axis=1)
    far = np.flatnonzero(dist >= FAR)
    if far.size == 0:
        return lo
    axis = -rel[far[-1]] / dist[far[-1]]
    lateral = np.linalg.norm(rel - (rel @ axis)[:, None] * axis[None, :], axis=1)
    off = np.flatnonzero(lateral >= AXIS_RADIUS)
    return lo if off.size == 0 else min(lo + int(off[-1]) + 1, hi)


def motion_onset(ee: np.ndarray, lo: int, hi: int) -> int:
    """First step in [lo, hi) from which the hand moves faster than ONSET (else hi): a lift
    that begins while the fingers are still settling on the object."""
    if hi - lo < 1 or hi >= len(ee):
        return hi
    speed = np.linalg.norm(np.diff(ee[lo:hi + 1], axis=0), axis=1)
    fast = np.flatnonzero(speed > ONSET)
    return lo + int(fast[0]) if fast.size else hi


def _part_for(task: Task, arg: str, parts: list[str]) -> str | None:
    """The body a region/knob predicate is about: wooden_cabinet_1_middle_region ->
    wooden_cabinet_1_cabinet_middle; flat_stove_1 (TurnOn) -> flat_stove_1_button."""
    owner, region = resolve_region(task, arg)
    candidates = [p for p in parts if p.startswith(owner + "_")]
    if region:
        key = region.removesuffix("_region").removesuffix("_side")
        hits = [p for p in candidates if p.endswith("_" + key) or f"_{key}" in p[len(owner):]]
        if hits:
            return hits[0]
    for word in ("button", "knob", "door", "handle"):
        hits = [p for p in candidates if word in p[len(owner):]]
        if hits:
            return hits[0]
    return owner if owner in parts else None


def _reasoning(kind: str, next_kind: str, obj: str, target: str, goal: str) -> str:
    return render("libero/reasoning.j2", kind=kind, next_kind=next_kind, obj=obj, target=target, goal=goal)


def grounded_plan(inp: PlanningInput) -> Plan:
    """A Plan for one episode from its BDDL goal and its gripper evidence (see module doc)."""
    t = len(inp.steps)
    if t < 1:
        raise ValueError("an episode needs at least one step to plan")
    try:
        task = _task(inp)
    except BDDLError as exc:
        raise ValueError(f"the task's BDDL is unreadable: {exc}") from None
    goal = list(inp.goal) or list(task.goal)
    ee = np.asarray(inp.ee_positions, dtype=np.float64).reshape(-1, 3) if inp.ee_positions else np.zeros((t, 3))
    cycles = grasp_cycles(inp, t)
    used: set[int] = set()
    parts = list(inp.distances)
    notes: list[str] = []

    # 1. Evidence per predicate: a grasp cycle of its object, else a first contact with its part.
    anchored: list[tuple[int, int, tuple[str, ...], Cycle | None, int | None, str | None]] = []
    for order, pred in enumerate(goal):
        name = pred[0]
        cycle = None
        owner = None
        if len(pred) >= 2:
            try:
                owner = resolve_region(task, pred[1])[0] if name in ("Open", "Close", "TurnOn", "TurnOff") else pred[1]
            except BDDLError:
                owner = pred[1]
        if name in ("On", "In", "Open", "Close", "TurnOn", "TurnOff"):
            for i, c in enumerate(cycles):
                if i not in used and c.obj == owner:
                    cycle = c
                    used.add(i)
                    break
        if cycle is not None:
            anchored.append((cycle.close_start, order, pred, cycle, None, None))
            continue
        part = _part_for(task, pred[1], parts) if len(pred) >= 2 and name not in ("On", "In") else (owner if owner in parts else None)
        contact = None
        if part is not None:
            near = np.flatnonzero(np.asarray(inp.distances[part]) < CONTACT)
            contact = int(near[0]) if near.size else int(np.argmin(inp.distances[part]))
        if contact is None:
            contact = t - 1
            notes.append(f"no evidence for ({' '.join(pred)}): placed at the end")
        anchored.append((contact, order, pred, None, contact, part))
    anchored.sort(key=lambda a: (a[0], a[1]))

    # 2. Subtask starts, predicate by predicate.
    texts: list[str] = []
    kinds: list[str] = []
    starts: list[int] = []
    words: list[tuple[str, str]] = []  # (object words, target words) for reasoning
    prev_end = 0
    for _, _, pred, cycle, contact, part in anchored:
        grasped = cycle is not None
        try:
            subtasks = phrasing.subtasks_for(task, pred, grasped)
        except (ValueError, BDDLError) as exc:
            notes.append(str(exc))
            continue
        obj_words, target_words = _pred_words(task, pred)
        if cycle is not None:
            grasp_at = ee[min(cycle.close_start, t - 1)]
            a = final_approach(ee, grasp_at, prev_end, cycle.close_start)
            held = motion_onset(ee, cycle.close_start + 1, cycle.close_stop)
            if pred[0] in ("On", "In"):
                release_at = ee[min(cycle.open_start, t - 1)]
                p = final_approach(ee, release_at, held, min(cycle.open_start, t - 1))
                bounds = [prev_end, a, held, p]
            elif pred[0] in ("TurnOn", "TurnOff"):  # a knob gripped and twisted: reach it, turn it
                bounds = [prev_end, a]
            else:
                bounds = [prev_end, a, held, min(cycle.open_start, t - 1)]
            end = cycle.open_stop
        else:
            assert contact is not None
            a = final_approach(ee, ee[contact], prev_end, contact)
            bounds = [prev_end, a][: len(subtasks)]
            if part is not None:
                touching = np.flatnonzero(np.asarray(inp.distances[part][contact:]) < CONTACT)
                end = contact + int(touching[-1]) + 1 if touching.size else contact + 1
            else:
                end = contact + 1
        for (text, kind), b in zip(subtasks, bounds):
            texts.append(text)
            kinds.append(kind)
            starts.append(int(b))
            words.append((obj_words, target_words))
        prev_end = max(prev_end, min(end, t - 1))

    if not texts:
        raise ValueError(f"no subtasks for the goal {goal}")
    starts, texts, kinds, words = _monotone(starts, texts, kinds, words, t)
    reasoning = [_reasoning(k, kinds[i + 1] if i + 1 < len(kinds) else "", w[0], w[1], inp.instruction)
                 for i, (k, w) in enumerate(zip(kinds, words))]
    provenance = {"planner": "grounded", "templates": template_hash("libero/reasoning.j2"),
                  "grasp_cycles": [[c.close_start, c.close_stop, c.open_start, c.obj] for c in cycles]}
    if notes:
        provenance["notes"] = notes
    return Plan(subtasks=texts, starts=starts, reasoning=reasoning, source="grounded", provenance=provenance, kinds=kinds)


def _pred_words(task: Task, pred: tuple[str, ...]) -> tuple[str, str]:
    if pred[0] in ("On", "In") and len(pred) == 3:
        return phrasing.object_words(task, pred[1]), phrasing.place_words(task, pred[2])
    if len(pred) >= 2:
        return phrasing.place_words(task, pred[1]).removeprefix("the "), ""
    return "", ""


def _monotone(starts: list[int], texts: list[str], kinds: list[str], words: list[tuple[str, str]], t: int):
    """Make starts strictly increasing from 0 and < t, dropping subtasks that have no room."""
    out_s: list[int] = []
    keep: list[int] = []
    for i, s in enumerate(starts):
        s = 0 if not out_s else max(s, out_s[-1] + 1)
        if s >= t:
            continue
        out_s.append(s)
        keep.append(i)
    return out_s, [texts[i] for i in keep], [kinds[i] for i in keep], [words[i] for i in keep]


class GroundedPlanner:
    """Planner protocol wrapper of grounded_plan (picklable, so it travels to worker processes)."""

    name = "grounded"

    def plan(self, inp: PlanningInput) -> Plan:
        return grounded_plan(inp)
