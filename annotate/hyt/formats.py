"""The text a sample shows the model in each modality, from the templates in prompts/hyt/.

    act     prompt: task prompt [+ gripper text] + "<act>"      target: actions
    think   prompt: task prompt [+ gripper text] + "<think>"    target: thought, then actions
    follow  prompt: thought [+ gripper text] + "<follow>"       target: actions

The modality tokens are plain text, as in the paper ("modality variables defined as simple
texts, such as <act>"), so no vocabulary change is needed for them. Rendering goes through
jinja2 with StrictUndefined (annotate.thoughts.templates.render) and is cached: a dataset has few distinct
(task, gripper, thought) combinations, so formatting costs a dictionary look-up per sample.
"""

from __future__ import annotations

from functools import lru_cache

from annotate.hyt.modality import MODALITIES, MODALITY_TOKENS
from annotate.thoughts.templates import render

TEMPLATES: dict[str, str] = {m: f"hyt/{m}.j2" for m in MODALITIES}


@lru_cache(maxsize=65536)
def prompt_text(modality: str, task_prompt: str, gripper_text: str | None, thought: str | None) -> str:
    """The instruction part of a sample (what the model conditions on), ending in the modality token."""
    if modality not in TEMPLATES:
        raise ValueError(f"unknown modality {modality!r}; expected one of {list(MODALITIES)}")
    if modality == "follow" and not thought:
        raise ValueError("the follow modality needs a thought to follow; frames without one are act-only")
    return render(TEMPLATES[modality], task_prompt=task_prompt, gripper_text=gripper_text, thought=thought,
                  token=MODALITY_TOKENS[modality])


def target_text(modality: str, thought: str | None) -> str:
    """The language part of the target: the thought in think mode, nothing otherwise.

    The action tokens follow it; they are ids, not text (see annotate.hyt.encode)."""
    if modality == "think":
        if not thought:
            raise ValueError("the think modality needs a thought to predict; frames without one are act-only")
        return thought
    return ""
