"""Local weights through transformers: the model's own chat template, greedy generation.

This is the backend for a machine without vLLM or without a GPU. Weights load once per process,
on the first call (so a planner can be pickled to workers before anything heavy exists), from a
local folder only (`local_files_only=True`; nothing is downloaded). Requests run one at a time:
batching with padding would make an answer depend on its batch mates, and the cache assumes an
answer depends only on its request.

Gemma-2's chat template has no system role (it raises on one): system text, if a caller sends
any, is folded into the first user turn, which is what Gemma's own documentation recommends.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from jinja2 import TemplateError

from annotate.plan.llm.types import ChatRequest, ChatResult, LLMSetupError, Message


def context_window(weights: Path) -> int:
    """The model's context window from its config (Gemma-2: 8192); 8192 when the config is silent."""
    try:
        with open(weights / "config.json", encoding="utf-8") as f:
            config = json.load(f)
    except (OSError, ValueError) as exc:
        raise LLMSetupError(f"cannot read {weights / 'config.json'}: {exc}") from None
    text_config = config.get("text_config") if isinstance(config.get("text_config"), dict) else {}
    value = config.get("max_position_embeddings") or text_config.get("max_position_embeddings") or 8192
    return int(value)


def fold_system_messages(messages: Sequence[Message]) -> list[Message]:
    """Merge system turns into the following user turn, for chat templates without a system role."""
    out: list[Message] = []
    pending: list[str] = []
    for m in messages:
        if m.role == "system":
            pending.append(m.content)
        elif m.role == "user" and pending:
            out.append(Message("user", "\n\n".join([*pending, m.content])))
            pending = []
        else:
            out.append(m)
    if pending:
        out.append(Message("user", "\n\n".join(pending)))
    return out


class TransformersClient:
    backend = "transformers"
    structured_output = False  # transformers' generate has no grammar: free text, parsed afterwards

    def __init__(self, model: str, weights: str | Path, *, device: str | None = None, dtype: str = "auto") -> None:
        self.model = model
        self.weights = Path(weights)
        self.device = device
        self.dtype = dtype
        self.context_tokens = context_window(self.weights)
        self._init_runtime()

    def _init_runtime(self) -> None:
        self._tokenizer: Any = None
        self._model: Any = None
        self._lock = threading.Lock()

    def __getstate__(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k not in ("_tokenizer", "_model", "_lock")}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._init_runtime()

    def _load_tokenizer(self) -> Any:
        if self._tokenizer is None:
            try:
                from transformers import AutoTokenizer
            except ImportError as exc:
                raise LLMSetupError(f"the transformers backend needs transformers ({exc}); "
                                    "install it with `pip install 'hyt-annotate[llm]'`") from None
            self._tokenizer = AutoTokenizer.from_pretrained(str(self.weights), local_files_only=True)
            if self._tokenizer.chat_template is None:
                raise LLMSetupError(f"the tokenizer in {self.weights} has no chat template; use an instruction-tuned "
                                    "checkpoint (e.g. google/gemma-2-9b-it)")
        return self._tokenizer

    def _load(self) -> tuple[Any, Any]:
        tokenizer = self._load_tokenizer()
        if self._model is None:
            import torch
            from transformers import AutoModelForCausalLM
            from transformers.utils import logging as hf_logging

            device = self.device or ("cuda" if torch.cuda.is_available() else "cpu")
            dtype: Any = self.dtype if self.dtype == "auto" else getattr(torch, self.dtype)
            hf_logging.disable_progress_bar()
            model = AutoModelForCausalLM.from_pretrained(str(self.weights), local_files_only=True, dtype=dtype)
            self._model = model.to(device).eval()
        return tokenizer, self._model

    def count_tokens(self, text: str) -> int:
        return len(self._load_tokenizer()(text, add_special_tokens=False)["input_ids"])

    def render(self, messages: Sequence[Message]) -> str:
        """The prompt text the model sees: its chat template applied, generation turn opened."""
        tokenizer = self._load_tokenizer()
        conversation = [m.to_json() for m in fold_system_messages(messages)]
        return tokenizer.apply_chat_template(conversation, tokenize=False, add_generation_prompt=True)

    def _generate(self, request: ChatRequest) -> ChatResult:
        import torch

        tokenizer, model = self._load()
        prompt = self.render(request.messages)
        add_special = tokenizer.bos_token is not None and not prompt.startswith(tokenizer.bos_token)
        enc = tokenizer(prompt, return_tensors="pt", add_special_tokens=add_special).to(model.device)
        n = int(enc["input_ids"].shape[1])
        if n + request.sampling.max_tokens > self.context_tokens:
            return ChatResult(None, error=f"the prompt has {n} tokens; with {request.sampling.max_tokens} answer tokens it "
                                          f"exceeds the model's context of {self.context_tokens}", backend=self.backend)
        kwargs: dict[str, Any] = {"max_new_tokens": request.sampling.max_tokens,
                                  "pad_token_id": tokenizer.pad_token_id if tokenizer.pad_token_id is not None else tokenizer.eos_token_id}
        if request.sampling.temperature > 0:
            torch.manual_seed(request.sampling.seed)
            kwargs.update(do_sample=True, temperature=request.sampling.temperature)
        else:
            kwargs.update(do_sample=False)
        with torch.inference_mode():
            out = model.generate(**enc, **kwargs)
        text = tokenizer.decode(out[0, n:], skip_special_tokens=True)
        return ChatResult(text, backend=self.backend)

    def complete(self, requests: Sequence[ChatRequest]) -> Iterator[tuple[int, ChatResult]]:
        for i, request in enumerate(requests):
            with self._lock:
                try:
                    result = self._generate(request)
                except LLMSetupError:
                    raise
                except (RuntimeError, ValueError, TemplateError) as exc:  # e.g. out of memory, a template error
                    result = ChatResult(None, error=f"transformers generation failed: {type(exc).__name__}: {exc}",
                                        backend=self.backend)
            yield i, result

    def close(self) -> None:
        self._model = None
