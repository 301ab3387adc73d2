"""The vLLM backend's parts that run without vLLM: request building, answer handling, selection.

vLLM itself needs a CUDA GPU and is not installed here; `sampling_params` takes vLLM's classes as
arguments, so the real function is exercised with stand-ins that have vLLM's keyword signature.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from annotate.plan.llm import LLMSetupError, make_client
from annotate.plan.llm.prompts import plan_schema, starts_schema
from annotate.plan.llm.types import ChatRequest, Message, Sampling
from annotate.plan.llm.vllm_client import VLLMClient, build_vllm_requests, result_from_output, sampling_params, vllm_usable


@dataclass
class StructuredOutputsParams:  # vLLM >= 0.12: vllm.sampling_params.StructuredOutputsParams
    json: dict[str, Any] | None = None


@dataclass
class SamplingParams:  # the keywords vllm.SamplingParams accepts that the backend uses
    temperature: float = 1.0
    max_tokens: int | None = 16
    seed: int | None = None
    structured_outputs: StructuredOutputsParams | None = None


def _requests() -> list[ChatRequest]:
    subtasks = ["pick up the bowl", "place the bowl on the plate"]
    return [
        ChatRequest((Message("user", "plan prompt"),), Sampling(max_tokens=512), plan_schema(), "plan"),
        ChatRequest((Message("system", "be brief"), Message("user", "subtask prompt"), Message("assistant", "{bad"),
                     Message("user", "again")), Sampling(max_tokens=384), starts_schema(subtasks, 80), "subtask_starts"),
        ChatRequest((Message("user", "free text"),)),
    ]


def test_each_request_carries_its_own_schema_and_greedy_sampling() -> None:
    built = build_vllm_requests(_requests())
    assert built[0].conversation == [{"role": "user", "content": "plan prompt"}]
    # Gemma-2 has no system role: system text joins the first user turn; turns still alternate.
    assert [m["role"] for m in built[1].conversation] == ["user", "assistant", "user"]
    assert built[1].conversation[0]["content"] == "be brief\n\nsubtask prompt"
    params = [sampling_params(b, SamplingParams, StructuredOutputsParams) for b in built]
    assert [p.temperature for p in params] == [0.0, 0.0, 0.0] and [p.seed for p in params] == [0, 0, 0]
    assert [p.max_tokens for p in params] == [512, 384, 512]
    assert params[0].structured_outputs.json["required"] == ["steps", "explanations"]  # type: ignore[union-attr]
    assert list(params[1].structured_outputs.json["properties"]) == ["pick up the bowl", "place the bowl on the plate"]  # type: ignore[union-attr]
    assert params[2].structured_outputs is None
    json.dumps([b.conversation for b in built])  # what LLM.chat receives is plain JSON-able data


def test_outputs_become_results() -> None:
    good = SimpleNamespace(outputs=[SimpleNamespace(text='{"a": 0}', finish_reason="stop")])
    assert result_from_output(good).text == '{"a": 0}' and result_from_output(good).backend == "vllm"
    empty = result_from_output(SimpleNamespace(outputs=[]))
    assert not empty.ok and "no completion" in (empty.error or "")
    assert not result_from_output(SimpleNamespace(outputs=[SimpleNamespace(text=None)])).ok


def _weights(tmp_path: Path) -> Path:
    folder = tmp_path / "gemma-2-9b-it"
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps({"max_position_embeddings": 8192}))
    (folder / "model.safetensors").write_bytes(b"")
    return folder


@pytest.fixture
def no_vllm(monkeypatch: pytest.MonkeyPatch) -> None:
    """Behave as on a machine without vLLM, whatever this one has."""
    monkeypatch.setitem(sys.modules, "vllm", None)


def test_vllm_is_chosen_only_where_it_can_run(tmp_path: Path, no_vllm: None) -> None:
    usable, why = vllm_usable()
    assert usable is False and "vllm is not installed" in why
    weights = _weights(tmp_path)
    with pytest.raises(LLMSetupError, match="--llm-backend vllm cannot run here: .*--llm-backend transformers"):
        make_client(str(weights), backend="vllm")
    assert make_client(str(weights)).backend == "transformers"  # auto falls back to transformers


def test_the_client_pickles_without_an_engine_and_says_how_to_get_vllm(tmp_path: Path, no_vllm: None) -> None:
    import pickle

    client = VLLMClient("google/gemma-2-9b-it", _weights(tmp_path), batch_size=2)
    assert client.context_tokens == 8192 and client.structured_output is True
    clone = pickle.loads(pickle.dumps(client))
    assert clone.weights == client.weights and clone._engine is None
    assert list(client.complete([])) == []
    with pytest.raises(LLMSetupError, match=r"pip install 'hyt-annotate\[vllm\]'"):
        list(client.complete(_requests()))
