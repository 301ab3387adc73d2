"""The LLM layer of the LIBERO path: the paper's plan and step-to-subtask prompts, answered by a
local or served model, validated, cached, and backed by the grounded planner.

    from annotate.plan.llm import planner_from_options
    planner = planner_from_options("gemma-2-9b", fallback=grounded_plan, llm_url="http://127.0.0.1:8000/v1")
    plan = planner.plan(planning_input)              # or planner.plan_many(inputs) for a batch

Modules, one job each: types (the client interface), models (names and local weights),
http_client / hf_client / vllm_client (backends), prompts (templates and the step table),
answers (parsing and validation), cache (the response cache), planner (the dialogue and the
fallback), factory (options -> client -> planner). Importing this package imports neither torch
nor transformers nor vLLM; a backend loads its libraries when it is first used.
"""

from annotate.plan.llm.answers import AnswerError, PlanAnswer, parse_plan, parse_starts
from annotate.plan.llm.cache import ResponseCache, request_key
from annotate.plan.llm.factory import default_cache_dir, make_client, planner_from_options
from annotate.plan.llm.models import MODEL_ALIASES, locate_weights, resolve_model
from annotate.plan.llm.planner import LLMPlanner, PlannerStats
from annotate.plan.llm.provenance import PROVENANCE_FIELDS, episode_provenance
from annotate.plan.llm.types import ChatRequest, ChatResult, LLMClient, LLMSetupError, Message, Sampling

__all__ = [
    "AnswerError", "ChatRequest", "ChatResult", "LLMClient", "LLMPlanner", "LLMSetupError", "MODEL_ALIASES",
    "Message", "PROVENANCE_FIELDS", "PlanAnswer", "PlannerStats", "ResponseCache", "Sampling", "default_cache_dir",
    "episode_provenance", "locate_weights", "make_client", "parse_plan", "parse_starts", "planner_from_options",
    "request_key", "resolve_model",
]
