"""Per-episode provenance of a plan, as flat meta/episodes columns (hyt/<field>).

Kept apart from the planner so a source can record provenance without loading the LLM stack.
"""

from __future__ import annotations

from typing import Any

from annotate.plan.contract import Plan

PROVENANCE_FIELDS: tuple[str, ...] = (
    "plan_source",  # "llm" or "grounded": which planner produced the episode's subtasks
    "llm_model",  # e.g. google/gemma-2-9b-it
    "llm_backend",  # vllm | transformers | openai-http: the backend that produced the answers used
    "llm_prompt_hash",  # hash of prompts/llm/{plan,subtasks,reask}.j2
    "llm_plan_attempts",  # answers asked for the plan prompt (1 = first answer valid)
    "llm_subtask_attempts",  # answers asked for the step-to-subtask prompt (0 = never reached)
    "llm_step_table",  # full | ranges | merged: how the timesteps were written into the prompt
    "llm_fallback_reason",  # "" when the LLM's labels were used, else why the fallback labelled it
)


def episode_provenance(plan: Plan) -> dict[str, Any]:
    """Every PROVENANCE_FIELDS entry for one plan, with empty defaults where a planner set none, so
    the meta/episodes columns have one type whether the LLM or the grounded planner labelled it."""
    out: dict[str, Any] = {name: "" for name in PROVENANCE_FIELDS}
    out["llm_plan_attempts"] = 0
    out["llm_subtask_attempts"] = 0
    out.update({k: v for k, v in plan.provenance.items() if k in out})
    out["plan_source"] = plan.source
    return out
