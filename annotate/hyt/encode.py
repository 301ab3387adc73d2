"""A plain sample -> model inputs for a PaliGemma-style processor (image + text prefix, suffix).

The sequence follows PaliGemma's prefix-LM layout:

    [<image> x N] <bos> prompt "\\n"  |  target text ids  action ids  <eos>
    \\______________ prefix _________/ \\____________ suffix (loss) ____________/

The prefix is the processor's own (`processor(images=..., text="<image>" + prompt)`), so image
tokens, <bos> and the "\\n" separator are exactly what the model was pretrained with (after the
first sample has shown that image processor + cached text ids reproduce it, those are used);
token_type_ids are 0 there (bidirectional attention) and 1 on the suffix (causal). Action bins
enter as token ids, never as text, because a bin id decoded to text and re-tokenized need not
give the same id back. Labels are -100 on the prefix, so the loss covers exactly the targets:
the thought (think), the action tokens, and the closing <eos> that ends generation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from annotate.hyt.action_tokenizer import ActionVocabulary
from annotate.hyt.modality import MODALITIES
from annotate.hyt.samples import PlainSample

IGNORE_INDEX = -100
_CACHE_SIZE = 65536


@dataclass
class Prefix:
    """The conditioning part of a sequence, as ids (plus pixel values when there is an image)."""

    input_ids: np.ndarray  # (L,) int64
    pixel_values: np.ndarray | None  # (C, H, W) float32


def check_processor(processor: Any) -> Any:
    """Refuse what is not a PaliGemma-style processor, before anything uses it; returns its tokenizer."""
    tokenizer = getattr(processor, "tokenizer", None)
    if tokenizer is None or not hasattr(processor, "image_processor"):
        raise TypeError(
            f"processor {type(processor).__name__} is not a PaliGemma-style processor (it needs .tokenizer "
            "and .image_processor, e.g. transformers.PaliGemmaProcessor); pass processor=None for plain samples"
        )
    for name in ("bos_token", "eos_token", "pad_token"):
        if getattr(tokenizer, name, None) is None:
            raise ValueError(f"the processor's tokenizer has no {name}; set one (tokenizer.{name} = ...) before training")
    return tokenizer


class SampleEncoder:
    """Turns plain samples into input_ids / attention_mask / token_type_ids / labels / pixel_values."""

    def __init__(self, processor: Any, vocabulary: ActionVocabulary) -> None:
        tokenizer = check_processor(processor)
        self.processor = processor
        self.tokenizer = tokenizer
        self.vocabulary = vocabulary
        self.image_token = getattr(processor, "image_token", "<image>")
        self.eos_id = int(tokenizer.eos_token_id)
        self.pad_id = int(tokenizer.pad_token_id)
        top = int(vocabulary.token_ids.max())
        if top >= len(tokenizer) and vocabulary.mode == "added":
            raise ValueError(f"action token id {top} is outside the tokenizer ({len(tokenizer)} ids)")
        # A plain dict (not functools.lru_cache) so the encoder pickles into spawned DataLoader workers.
        self._cache: dict[str, tuple[int, ...]] = {}
        self._layout_checked: bool | None = None  # None: not yet compared with the processor
        self._image_ids = np.zeros(0, dtype=np.int64)

    def _text_ids(self, text: str) -> tuple[int, ...]:
        ids = self._cache.get(text)
        if ids is None:
            if len(self._cache) >= _CACHE_SIZE:
                self._cache.clear()
            ids = self._cache[text] = self._tokenize(text)
        return ids

    def _tokenize(self, text: str) -> tuple[int, ...]:
        ids = self.tokenizer(text, add_special_tokens=False)["input_ids"]
        clash = self.vocabulary.is_action(np.asarray(ids, dtype=np.int64))
        if clash.any():
            raise ValueError(
                f"text {text!r} tokenizes into action token ids {np.asarray(ids)[clash].tolist()}: the last "
                f"{self.vocabulary.n_bins} ids of this vocabulary are ordinary text tokens. Use "
                "action_tokens='added' (new tokens for the bins) or a tokenizer whose last ids are unused"
            )
        return tuple(ids)

    def prefix(self, prompt: str, image: Any | None) -> Prefix:
        """The prefix ids of a prompt (and the image's pixel values): the processor's layout."""
        if image is None:
            return Prefix(self._text_prefix(prompt), None)
        if self._layout_checked:
            pixels = self.processor.image_processor(images=image, return_tensors="np")["pixel_values"][0]
            ids = np.concatenate([self._image_ids, self._text_prefix(prompt)])
            return Prefix(ids, np.asarray(pixels, dtype=np.float32))
        full = self._processor_prefix(prompt, image)
        if self._layout_checked is None:
            # The fast path (image processor + cached text ids) skips the processor's per-call
            # tokenization and argument handling (2-3x on the image path), but only once it has
            # reproduced the processor's own output exactly; otherwise every call goes through it.
            n = int(getattr(self.processor, "image_seq_length", 0) or 0)
            self._image_ids = np.full(n, getattr(self.processor, "image_token_id", -1), dtype=np.int64)
            fast = np.concatenate([self._image_ids, self._text_prefix(prompt)])
            pixels = self.processor.image_processor(images=image, return_tensors="np")["pixel_values"][0]
            self._layout_checked = bool(np.array_equal(fast, full.input_ids) and np.array_equal(pixels, full.pixel_values))
        return full

    def _text_prefix(self, prompt: str) -> np.ndarray:
        """<bos> prompt "\\n" as ids: PaliGemma's prefix after its image tokens."""
        return np.asarray((int(self.tokenizer.bos_token_id), *self._text_ids(prompt + "\n")), dtype=np.int64)

    def _processor_prefix(self, prompt: str, image: Any) -> Prefix:
        out = self.processor(images=image, text=self.image_token + prompt, return_tensors="np")
        ids = np.asarray(out["input_ids"][0], dtype=np.int64)
        text_part = ids[ids != getattr(self.processor, "image_token_id", -1)]
        if self.vocabulary.is_action(text_part).any():
            self._tokenize(prompt + "\n")  # raises the explanatory error
        return Prefix(ids, np.asarray(out["pixel_values"][0], dtype=np.float32))

    def suffix(self, sample: PlainSample) -> np.ndarray:
        """The target ids: thought (think only), the action tokens, <eos>."""
        parts: list[np.ndarray] = []
        if sample["target"]:
            parts.append(np.asarray(self._text_ids(sample["target"]), dtype=np.int64))
        parts.append(self.vocabulary.ids(np.asarray(sample["action_bins"], dtype=np.int64)))
        parts.append(np.array([self.eos_id], dtype=np.int64))
        return np.concatenate(parts)

    def encode(self, sample: PlainSample) -> dict[str, Any]:
        """Model inputs of one sample (1-d tensors), plus its modality code and frame index."""
        prefix = self.prefix(sample["prompt"], sample["image"])
        suffix = self.suffix(sample)
        input_ids = np.concatenate([prefix.input_ids, suffix])
        n_prefix = len(prefix.input_ids)
        token_type = np.concatenate([np.zeros(n_prefix, dtype=np.int64), np.ones(len(suffix), dtype=np.int64)])
        labels = np.where(token_type == 1, input_ids, IGNORE_INDEX)
        out: dict[str, Any] = {
            "input_ids": torch.from_numpy(input_ids),
            "attention_mask": torch.ones(len(input_ids), dtype=torch.long),
            "token_type_ids": torch.from_numpy(token_type),
            "labels": torch.from_numpy(labels),
            "modality": MODALITIES.index(sample["modality"]),
            "index": int(sample["index"]),
        }
        if prefix.pixel_values is not None:
            out["pixel_values"] = torch.from_numpy(prefix.pixel_values)
        return out
