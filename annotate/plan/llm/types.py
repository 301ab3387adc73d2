"""The one typed interface every LLM backend implements, and the records that cross it.

The planner never knows whether an answer came from vLLM on a GPU, from transformers on a CPU
or from an OpenAI-compatible server: it builds `ChatRequest`s, hands a batch to an `LLMClient`
and reads `ChatResult`s. Results stream back in completion order (not request order) so the
response cache can store each answer the moment it arrives: a run killed mid-batch loses only
the calls that were still in flight.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

Role = Literal["system", "user", "assistant"]


class LLMSetupError(Exception):
    """The model cannot be used at all (no weights, no server, no package): raised at start,
    before any episode is touched, with one message saying what was looked for and how to fix it."""


@dataclass(frozen=True)
class Message:
    role: Role
    content: str

    def to_json(self) -> dict[str, str]:
        return {"role": self.role, "content": self.content}


@dataclass(frozen=True)
class Sampling:
    """Decoding parameters. Greedy by default: the same prompt must give the same labels, and the
    response cache is only sound when the answer is a function of its key."""

    temperature: float = 0.0
    max_tokens: int = 512
    seed: int = 0

    def to_json(self) -> dict[str, Any]:
        return {"temperature": self.temperature, "max_tokens": self.max_tokens, "seed": self.seed}


@dataclass(frozen=True)
class ChatRequest:
    """One chat completion: the conversation so far and, optionally, a JSON schema the answer must
    follow (honoured by vLLM's structured outputs and by servers that accept `response_format`)."""

    messages: tuple[Message, ...]
    sampling: Sampling = Sampling()
    schema: dict[str, Any] | None = field(default=None, compare=False)
    schema_name: str = "answer"

    def messages_json(self) -> list[dict[str, str]]:
        return [m.to_json() for m in self.messages]


@dataclass(frozen=True)
class ChatResult:
    """The model's text, or why there is none (after the backend's own retries)."""

    text: str | None
    error: str | None = None
    backend: str = ""
    cached: bool = False

    @property
    def ok(self) -> bool:
        return self.text is not None


class LLMClient(Protocol):
    """A chat model behind some backend.

    `model` is the model id recorded as provenance (e.g. google/gemma-2-9b-it), `backend` one of
    "vllm", "transformers", "openai-http"; `structured_output` says whether the backend enforces a
    request's JSON schema (the prompts then name the schema's keys); `context_tokens` is the
    model's window and `count_tokens` measures text against it. `complete` yields (request index, result) pairs as
    answers arrive; every request gets exactly one result (failures are results with `error`).
    Clients are picklable: pickling keeps the configuration and drops live resources (loaded
    weights, connections, thread pools), which are rebuilt lazily on first use in the new process.
    """

    model: str
    backend: str
    structured_output: bool
    context_tokens: int

    def complete(self, requests: Sequence[ChatRequest]) -> Iterator[tuple[int, ChatResult]]: ...

    def count_tokens(self, text: str) -> int: ...

    def close(self) -> None: ...
