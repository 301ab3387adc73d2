"""One HyT optimisation step, and the per-modality losses a researcher watches.

The objective is the paper's Monte Carlo estimate: the batch already mixes act / think / follow
samples in the sampling proportions, so the step is a plain next-token NLL over the target
tokens (labels != -100), with no per-modality weights. Per-modality token-mean losses are
reported beside it, because an act loss that stalls while think improves is exactly what HyT
runs need to see. The model is any Hugging Face causal VLM taking the collated inputs
(PaliGemmaForConditionalGeneration in the paper and the tests).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F

from annotate.hyt.action_tokenizer import ActionVocabulary
from annotate.hyt.collate import model_inputs
from annotate.hyt.encode import IGNORE_INDEX
from annotate.hyt.modality import MODALITIES


@dataclass(frozen=True)
class StepResult:
    loss: float
    loss_by_modality: dict[str, float]  # token-mean NLL of the modalities present in the batch
    target_tokens: int


def ensure_vocabulary(model: Any, vocabulary: ActionVocabulary, tokenizer: Any | None = None) -> None:
    """Make the model's embeddings cover every action token id (resizing for added tokens)."""
    size = model.get_input_embeddings().weight.shape[0]
    need = max(int(vocabulary.token_ids.max()) + 1, len(tokenizer) if tokenizer is not None else 0)
    if need > size:
        if vocabulary.mode == "last":
            raise ValueError(f"action token id {need - 1} is outside the model's vocabulary of {size}; pass "
                             f"vocab_size={size} (the model's) to HyTDataset")
        model.resize_token_embeddings(need)


def modality_losses(logits: torch.Tensor, labels: torch.Tensor, modality: torch.Tensor) -> dict[str, float]:
    """Token-mean next-token NLL per modality (logits (B, L, V), labels (B, L), modality (B,))."""
    shift_logits = logits[:, :-1].float()
    shift_labels = labels[:, 1:]
    nll = F.cross_entropy(shift_logits.reshape(-1, shift_logits.shape[-1]), shift_labels.reshape(-1),
                          ignore_index=IGNORE_INDEX, reduction="none").view(shift_labels.shape)
    mask = shift_labels != IGNORE_INDEX
    out: dict[str, float] = {}
    for code, name in enumerate(MODALITIES):
        rows = modality == code
        tokens = mask[rows]
        if tokens.any():
            out[name] = float(nll[rows][tokens].mean())
    return out


def training_step(model: Any, batch: dict[str, torch.Tensor], optimizer: torch.optim.Optimizer,
                  max_grad_norm: float | None = 1.0) -> StepResult:
    """Forward, backward, clip, step on one collated batch; returns the losses."""
    model.train()
    device = next(model.parameters()).device
    inputs = {k: v.to(device) for k, v in model_inputs(batch).items()}
    out = model(**inputs)
    loss = out.loss
    if not torch.isfinite(loss):
        raise FloatingPointError(f"loss is {loss.item()} on batch indices {batch['index'][:8].tolist()}...")
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if max_grad_norm is not None:
        torch.nn.utils.clip_grad_norm_(model.parameters(), max_grad_norm)
    optimizer.step()
    with torch.no_grad():
        by_modality = modality_losses(out.logits.detach(), inputs["labels"], batch["modality"].to(device))
    return StepResult(loss=float(loss.detach()), loss_by_modality=by_modality,
                      target_tokens=int((inputs["labels"][:, 1:] != IGNORE_INDEX).sum()))
