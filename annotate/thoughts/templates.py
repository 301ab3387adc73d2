"""Thoughts and prompts rendered from labels with the jinja2 templates in prompts/.

Templates use StrictUndefined, so a template that names a value the code does not pass fails
loudly instead of writing an empty string into thousands of rows. Per-step text is rendered once
per distinct (subtask, direction) pair and broadcast, so thoughts cost a handful of renders per
episode, not one per step.
"""

from __future__ import annotations

import hashlib
from functools import cache, lru_cache
from typing import Any

import jinja2
import numpy as np

from annotate.episode import Segment
from annotate.labels.motion import PHRASES, MotionThresholds, direction_codes
from annotate.resources import resource_dir


@cache
def environment() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(resource_dir("prompts"))),
        undefined=jinja2.StrictUndefined,
        autoescape=False,
        keep_trailing_newline=False,
    )


def render(template: str, **context: Any) -> str:
    """Render prompts/<template> with `context`; surrounding whitespace is stripped."""
    return environment().get_template(template).render(**context).strip()


def template_hash(*templates: str) -> str:
    """A short content hash of templates, recorded as provenance next to what they produced."""
    h = hashlib.sha256()
    for name in templates:
        h.update(name.encode())
        h.update((resource_dir("prompts") / name).read_bytes())
    return h.hexdigest()[:16]


_PHRASE_LIST = PHRASES.tolist()


@lru_cache(maxsize=4096)
def _thought(subtask: str, move: str | None) -> str:
    """Rendered once per distinct pair per process: subtasks repeat across episodes."""
    return render("thought.j2", subtask=subtask, move=move)


def task_prompt(task: str) -> str:
    """The paper's 'What should the robot do to {task}?' for a task description."""
    task = task.strip().rstrip(".")
    if task[:1].isupper() and not task[1:2].isupper():  # "Place the ..." -> "place the ..."
        task = task[0].lower() + task[1:]
    return render("task_prompt.j2", task=task)


def step_labels(
    segments: list[Segment], positions: np.ndarray, thresholds: MotionThresholds
) -> dict[str, Any]:
    """Per-step subtask and motion columns for a tiling of the episode into segments.

    `positions` are the T+1 end-effector positions (world frame, metres) of the observations.
    Returns the schema's subtask, subtask_index, subtask_kind, moving, move, motion and thought
    columns, each of length T; off moving subtasks move is '' and motion [0, 0, 0] (no nulls:
    LeRobot's collate cannot batch them; `moving` says which steps have a direction).
    Written for few numpy calls per episode: a call costs about a microsecond, a step a few
    nanoseconds, so an episode's fixed cost is what limits labelling throughput.
    """
    lengths = [s.stop - s.start for s in segments]
    if segments[0].start != 0 or any(a.stop != b.start for a, b in zip(segments, segments[1:])):
        raise ValueError("segments must tile the steps 0..T without gaps")
    num_steps = segments[-1].stop
    if positions.shape[0] != num_steps + 1:
        raise ValueError(f"{positions.shape[0]} positions for {num_steps} steps; expected T+1")
    seg_of_step = np.repeat(np.arange(len(segments), dtype=np.int32), lengths)
    moving = np.repeat(np.array([s.moving for s in segments]), lengths)
    # d[t] = p[end of t's segment] - p[t], the end being the observation after its last action
    displacement = positions[np.repeat(np.array([s.stop for s in segments]), lengths)] - positions[:num_steps]
    codes = direction_codes(displacement, thresholds).astype(np.int32)
    codes[~moving] = -1

    text_list = [s.text for s in segments]
    # One render per run of equal (segment, direction): a handful per episode.
    pair = seg_of_step * 32 + codes
    run_start = np.flatnonzero(np.diff(pair, prepend=-1))
    run_text = [
        _thought(text_list[seg], _PHRASE_LIST[code] if code >= 0 else None)
        for seg, code in zip(seg_of_step[run_start].tolist(), codes[run_start].tolist())
    ]
    thought = np.repeat(np.array(run_text, dtype=object), np.diff(run_start, append=num_steps))
    return {
        "thought": thought,
        "subtask": np.array(text_list, dtype=object)[seg_of_step],
        "subtask_index": seg_of_step.astype(np.int64),
        "subtask_kind": np.array([s.kind for s in segments], dtype=object)[seg_of_step],
        "moving": moving,
        "move": np.where(moving, PHRASES[codes], ""),  # codes are -1 off moving steps: replaced here
        "motion": np.where(moving[:, None], displacement, 0.0).astype(np.float32),
    }
