"""Running a HyT-trained model in its three modes (paper, "Inference Time").

    act     task prompt + <act>       -> D action tokens, decoded at once (fast, the default mode)
    think   task prompt + <think>     -> a thought, then D action tokens (reads the intention)
    follow  given thought + <follow>  -> D action tokens (instruction following, e.g. an oracle)

Prompts come from the same templates and the same encoder as training, so train / test formats
cannot drift apart. Decoding is greedy and constrained: where an action token is due, only the
256 action ids are allowed, so every answer decodes into a valid action; after the D-th action
token only <eos> is. In think mode the thought phase is free text (no <eos>, <pad> or <image>)
and ends at the first action token the model emits, or after `max_thought_tokens` (default 256,
room for LIBERO's multi-line chains of thought as well as ClevrSkills' one-liners).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from annotate.hyt.action_tokenizer import ActionTokenizer, ActionVocabulary
from annotate.hyt.encode import SampleEncoder
from annotate.hyt.formats import prompt_text


@dataclass(frozen=True)
class Prediction:
    """What one inference call produced."""

    modality: str
    actions: np.ndarray  # (D,) float32, decoded from the bins
    bins: np.ndarray  # (D,) int64
    thought: str | None  # the generated thought (think) or the given one (follow)
    generated_ids: tuple[int, ...]


class _ActionPhase:
    """Constrains generation to [thought] then exactly D action tokens then <eos> (a logits processor
    for `generate`; a plain callable, so importing this module does not import transformers)."""

    def __init__(self, prompt_length: int, vocabulary: ActionVocabulary, action_dim: int, eos_id: int,
                 banned_in_thought: list[int], think: bool, max_thought_tokens: int, vocab_size: int) -> None:
        self.prompt_length = prompt_length
        self.vocabulary = vocabulary
        self.action_dim = action_dim
        self.eos_id = eos_id
        self.think = think
        self.max_thought_tokens = max_thought_tokens
        self.action_mask = torch.zeros(vocab_size, dtype=torch.bool)
        self.action_mask[torch.as_tensor(vocabulary.token_ids)] = True
        self.banned = torch.as_tensor(banned_in_thought, dtype=torch.long)

    def __call__(self, input_ids: torch.LongTensor, scores: torch.FloatTensor) -> torch.FloatTensor:
        scores = scores.clone()
        generated = input_ids[:, self.prompt_length :].cpu().numpy()
        for row, ids in enumerate(generated):
            is_action = self.vocabulary.is_action(ids)
            if self.think and not is_action.any():
                if len(ids) < self.max_thought_tokens:
                    scores[row, self.banned] = -torch.inf
                    continue
                emitted = 0
            else:
                first = int(np.argmax(is_action)) if self.think else 0
                emitted = len(ids) - first
            if emitted < self.action_dim:
                scores[row, ~self.action_mask.to(scores.device)] = -torch.inf
            else:
                eos = scores[row, self.eos_id].clone()
                scores[row] = -torch.inf
                scores[row, self.eos_id] = eos if torch.isfinite(eos) else 0.0
        return scores


class HyTPolicy:
    """A trained model, its processor and action binning, queried in act / think / follow mode."""

    def __init__(self, model: Any, processor: Any, action_tokenizer: ActionTokenizer, vocabulary: ActionVocabulary,
                 max_thought_tokens: int = 256) -> None:
        size = model.get_output_embeddings().weight.shape[0]
        if int(vocabulary.token_ids.max()) >= size:
            raise ValueError(f"action token id {int(vocabulary.token_ids.max())} is outside the model's output vocabulary "
                             f"of {size}; call annotate.hyt.ensure_vocabulary(model, vocabulary, tokenizer) first")
        self.model = model
        self.processor = processor
        self.action_tokenizer = action_tokenizer
        self.vocabulary = vocabulary
        self.encoder = SampleEncoder(processor, vocabulary)
        self.max_thought_tokens = max_thought_tokens
        tok = processor.tokenizer
        banned = {tok.eos_token_id, tok.pad_token_id, tok.bos_token_id, getattr(processor, "image_token_id", None)}
        self._banned = sorted(int(i) for i in banned if i is not None)

    @classmethod
    def from_dataset(cls, model: Any, dataset: Any, **kwargs: Any) -> HyTPolicy:
        """The policy matching a tokenized HyTDataset's processor, binning and action vocabulary."""
        if dataset.processor is None:
            raise ValueError("the dataset has no processor (plain samples); build it with the processor the model uses")
        return cls(model, dataset.processor, dataset.action_tokenizer, dataset.vocabulary, **kwargs)

    def act(self, image: Any, task_prompt: str, gripper_text: str | None = None) -> Prediction:
        """Actions straight from the task (the paper's default, as fast as a plain VLA)."""
        return self._run("act", prompt_text("act", task_prompt, gripper_text, None), image, None)

    def think(self, image: Any, task_prompt: str, gripper_text: str | None = None) -> Prediction:
        """A thought, then actions conditioned on it."""
        return self._run("think", prompt_text("think", task_prompt, gripper_text, None), image, None)

    def follow(self, image: Any, thought: str, gripper_text: str | None = None) -> Prediction:
        """Actions that carry out a given thought (e.g. an oracle's 'move to the red cube, move: left')."""
        if not thought or not thought.strip():
            raise ValueError("follow mode needs a non-empty thought to follow")
        return self._run("follow", prompt_text("follow", "", gripper_text, thought), image, thought)

    @torch.no_grad()
    def _run(self, modality: str, prompt: str, image: Any, given_thought: str | None) -> Prediction:
        from transformers import LogitsProcessorList

        prefix = self.encoder.prefix(prompt, image)
        device = next(self.model.parameters()).device
        ids = torch.from_numpy(prefix.input_ids)[None].to(device)
        inputs: dict[str, torch.Tensor] = {"input_ids": ids, "attention_mask": torch.ones_like(ids),
                                           "token_type_ids": torch.zeros_like(ids)}
        if prefix.pixel_values is not None:
            inputs["pixel_values"] = torch.from_numpy(prefix.pixel_values)[None].to(device, self.model.dtype)
        think = modality == "think"
        dims = self.action_tokenizer.dims
        vocab_size = self.model.get_output_embeddings().weight.shape[0]
        phase = _ActionPhase(ids.shape[1], self.vocabulary, dims, self.encoder.eos_id, self._banned, think,
                             self.max_thought_tokens, vocab_size)
        self.model.eval()
        out = self.model.generate(
            **inputs, do_sample=False, max_new_tokens=(self.max_thought_tokens if think else 0) + dims + 1,
            logits_processor=LogitsProcessorList([phase]), eos_token_id=self.encoder.eos_id,
            pad_token_id=self.encoder.pad_id,
        )
        generated = out[0, ids.shape[1] :].cpu().numpy()
        is_action = self.vocabulary.is_action(generated)
        if is_action.sum() < dims:
            raise RuntimeError(f"generation produced {int(is_action.sum())} action tokens, expected {dims}")
        first = int(np.argmax(is_action))
        action_ids = generated[first : first + dims]
        bins = self.vocabulary.bins(action_ids)
        thought = given_thought
        if think:
            thought = self.processor.tokenizer.decode(generated[:first].tolist(), skip_special_tokens=True).strip()
        return Prediction(modality=modality, actions=self.action_tokenizer.decode(bins), bins=bins,
                          thought=thought, generated_ids=tuple(int(i) for i in generated))
