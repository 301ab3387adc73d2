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
from annotate.motion import PHRASES, MotionThresholds, direction_codes, displacement_to_segment_end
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


@lru_cache(maxsize=65536)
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
    Returns the schema's subtask, subtask_index, subtask_kind, moving, move, thought columns and
    `motion` as (values, moving mask), each of length T; move / thought hold None where null.
    """
    bounds = np.array([(s.start, s.stop, s.moving) for s in segments], dtype=np.int64)
    starts, stops, moving_seg = bounds[:, 0], bounds[:, 1], bounds[:, 2].astype(bool)
    lengths = stops - starts
    seg_of_step = np.repeat(np.arange(len(segments), dtype=np.int32), lengths)
    moving = np.repeat(moving_seg, lengths)

    displacement = displacement_to_segment_end(positions, starts, stops)
    codes = direction_codes(displacement, thresholds).astype(np.int32)
    codes[~moving] = -1

    texts = np.array([s.text for s in segments], dtype=object)
    kinds = np.array([s.kind for s in segments], dtype=object)
    # One render per run of equal (segment, direction): a handful per episode.
    pair = seg_of_step * 32 + codes
    run_start = np.flatnonzero(np.concatenate(([True], pair[1:] != pair[:-1])))
    run_len = np.diff(np.append(run_start, len(pair)))
    run_text = [
        _thought(texts[seg_of_step[i]], PHRASES[codes[i]] if codes[i] >= 0 else None) for i in run_start.tolist()
    ]
    thought = np.repeat(np.array(run_text, dtype=object), run_len)

    move = np.where(moving, PHRASES[codes], None)  # codes are -1 off moving steps: masked here
    return {
        "thought": thought,
        "subtask": texts[seg_of_step],
        "subtask_index": seg_of_step,
        "subtask_kind": kinds[seg_of_step],
        "moving": moving,
        "move": move,
        "motion": (displacement.astype(np.float32), moving),  # values, and where they are not null
    }
