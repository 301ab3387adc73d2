"""Batches of encoded samples: right-padded ids and masks, stacked pixel values.

Right padding, because training computes every position at once and PaliGemma's positions count
from the start of the sequence; padded positions get attention_mask 0, labels -100 (no loss) and
token_type_ids 1 (causal, so no prefix token can see them even through the bidirectional block).
`modality` (codes into MODALITIES) and `index` ride along for per-modality logging; pass
`model_inputs(batch)` to the model.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

from annotate.hyt.encode import IGNORE_INDEX

MODEL_INPUTS = ("input_ids", "attention_mask", "token_type_ids", "labels", "pixel_values")


class HyTCollator:
    """collate_fn for a DataLoader over a tokenized HyTDataset."""

    def __init__(self, pad_token_id: int, pad_to_multiple_of: int | None = None) -> None:
        self.pad_token_id = int(pad_token_id)
        self.pad_to_multiple_of = pad_to_multiple_of

    def __call__(self, samples: Sequence[dict[str, Any]]) -> dict[str, torch.Tensor]:
        if not samples:
            raise ValueError("cannot collate an empty batch")
        if "input_ids" not in samples[0]:
            raise TypeError("HyTCollator batches tokenized samples; build the HyTDataset with a processor "
                            "(plain samples, processor=None, batch with collate_fn=list)")
        length = max(len(s["input_ids"]) for s in samples)
        if self.pad_to_multiple_of:
            m = self.pad_to_multiple_of
            length = -(-length // m) * m
        n = len(samples)
        fills = {"input_ids": self.pad_token_id, "attention_mask": 0, "token_type_ids": 1, "labels": IGNORE_INDEX}
        batch = {k: torch.full((n, length), v, dtype=torch.long) for k, v in fills.items()}
        for i, s in enumerate(samples):
            size = len(s["input_ids"])
            for key in fills:
                batch[key][i, :size] = s[key]
        with_pixels = ["pixel_values" in s for s in samples]
        if any(with_pixels):
            if not all(with_pixels):
                raise ValueError("some samples of the batch have pixel values and some do not")
            batch["pixel_values"] = torch.stack([s["pixel_values"] for s in samples])
        batch["modality"] = torch.tensor([s["modality"] for s in samples], dtype=torch.long)
        batch["index"] = torch.tensor([s["index"] for s in samples], dtype=torch.long)
        return batch


def model_inputs(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The keys of a batch the model's forward takes."""
    return {k: v for k, v in batch.items() if k in MODEL_INPUTS}


def plain_batch(samples: list[Any]) -> list[Any]:
    """collate_fn for plain samples (processor=None): the list itself (module-level, so it pickles)."""
    return samples
