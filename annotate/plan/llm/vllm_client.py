"""vLLM offline batch inference on a GPU, with the answer schema enforced during decoding.

A batch of requests becomes one `LLM.chat(conversations, [SamplingParams, ...])` call; each
request carries its own `StructuredOutputsParams(json=schema)` (vLLM >= 0.12; the older
`guided_json` field is gone), because the step-to-subtask schema names the episode's own subtasks.
Batches are cut at `batch_size` so a crash loses at most one batch of answers (the cache keeps
everything before it). vLLM is imported on first use only: this module, its request building
and its answer handling work, and are tested, on machines without vLLM.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from annotate.plan.llm.hf_client import context_window, fold_system_messages
from annotate.plan.llm.types import ChatRequest, ChatResult, LLMSetupError


@dataclass(frozen=True)
class VLLMRequest:
    """One request in the form vLLM's chat API takes it, before vLLM's own classes are built."""

    conversation: list[dict[str, str]]
    sampling: dict[str, Any]  # SamplingParams keyword arguments
    json_schema: dict[str, Any] | None


def build_vllm_requests(requests: Sequence[ChatRequest]) -> list[VLLMRequest]:
    return [
        VLLMRequest(
            conversation=[m.to_json() for m in fold_system_messages(r.messages)],
            sampling={"temperature": r.sampling.temperature, "max_tokens": r.sampling.max_tokens, "seed": r.sampling.seed},
            json_schema=r.schema,
        )
        for r in requests
    ]


def sampling_params(vllm_request: VLLMRequest, sampling_cls: Any, structured_cls: Any) -> Any:
    """vLLM's SamplingParams for one request (classes passed in, so this runs without vLLM in tests)."""
    structured = structured_cls(json=vllm_request.json_schema) if vllm_request.json_schema is not None else None
    return sampling_cls(**vllm_request.sampling, structured_outputs=structured)


def result_from_output(output: Any) -> ChatResult:
    """A ChatResult from one vLLM RequestOutput (`.outputs[0].text`, `.finish_reason`)."""
    completions = getattr(output, "outputs", None) or []
    if not completions:
        return ChatResult(None, error="vLLM returned no completion for the request", backend=VLLMClient.backend)
    text = getattr(completions[0], "text", None)
    if not isinstance(text, str):
        return ChatResult(None, error="vLLM returned a completion without text", backend=VLLMClient.backend)
    return ChatResult(text, backend=VLLMClient.backend)


def vllm_usable() -> tuple[bool, str]:
    """Whether this machine can run vLLM: the package is installed and torch sees a CUDA GPU."""
    try:
        installed = importlib.util.find_spec("vllm") is not None
    except (ImportError, ValueError):  # a broken or deliberately hidden install
        installed = False
    if not installed:
        return False, "vllm is not installed (pip install 'hyt-annotate[vllm]')"
    try:
        import torch
    except ImportError:
        return False, "torch is not installed"
    if not torch.cuda.is_available():
        return False, "torch sees no CUDA GPU"
    return True, ""


class VLLMClient:
    backend = "vllm"
    structured_output = True

    def __init__(
        self,
        model: str,
        weights: str | Path,
        *,
        dtype: str = "bfloat16",
        max_model_len: int | None = None,
        gpu_memory_utilization: float = 0.9,
        tensor_parallel_size: int = 1,
        batch_size: int = 256,
    ) -> None:
        self.model = model
        self.weights = Path(weights)
        self.dtype = dtype
        self.context_tokens = max_model_len or min(context_window(self.weights), 8192)
        self.gpu_memory_utilization = gpu_memory_utilization
        self.tensor_parallel_size = tensor_parallel_size
        self.batch_size = batch_size
        self._init_runtime()

    def _init_runtime(self) -> None:
        self._engine: Any = None
        self._tokenizer: Any = None

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k not in ("_engine", "_tokenizer")}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._init_runtime()

    def _load(self) -> Any:
        if self._engine is None:
            try:
                from vllm import LLM
            except ImportError as exc:
                raise LLMSetupError(f"the vLLM backend needs vllm ({exc}); install it with "
                                    "`pip install 'hyt-annotate[vllm]'` on a GPU machine, or pass --llm-backend transformers") from None
            self._engine = LLM(model=str(self.weights), tokenizer=str(self.weights), dtype=self.dtype,
                               max_model_len=self.context_tokens, gpu_memory_utilization=self.gpu_memory_utilization,
                               tensor_parallel_size=self.tensor_parallel_size, seed=0)
        return self._engine

    def count_tokens(self, text: str) -> int:
        if self._tokenizer is None:
            from transformers import AutoTokenizer

            self._tokenizer = AutoTokenizer.from_pretrained(str(self.weights), local_files_only=True)
        return len(self._tokenizer(text, add_special_tokens=False)["input_ids"])

    def complete(self, requests: Sequence[ChatRequest]) -> Iterator[tuple[int, ChatResult]]:
        if not requests:
            return
        engine = self._load()
        from vllm import SamplingParams
        from vllm.sampling_params import StructuredOutputsParams

        for base in range(0, len(requests), self.batch_size):
            chunk = build_vllm_requests(requests[base:base + self.batch_size])
            params = [sampling_params(r, SamplingParams, StructuredOutputsParams) for r in chunk]
            try:
                outputs = engine.chat([r.conversation for r in chunk], sampling_params=params, use_tqdm=False)
            except (RuntimeError, ValueError) as exc:
                for j in range(len(chunk)):
                    yield base + j, ChatResult(None, error=f"vLLM generation failed: {type(exc).__name__}: {exc}",
                                               backend=self.backend)
                continue
            for j, output in enumerate(outputs):
                yield base + j, result_from_output(output)

    def close(self) -> None:
        self._engine = None
