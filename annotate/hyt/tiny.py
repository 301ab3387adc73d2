"""A tiny random PaliGemma-2 and its processor, built offline: tests, benchmarks, smoke runs.

Real architecture, toy size: PaliGemmaForConditionalGeneration with a Gemma-2 language model
(as PaliGemma-2, the paper's base) and a SigLIP vision tower, randomly initialised from configs,
with a real PaliGemmaProcessor around a byte-level BPE tokenizer trained on the dataset's own
texts and a SigLIP image processor. Nothing is downloaded. Like the real PaliGemma tokenizer, the
last 256 ids end up being <loc>/<seg> tokens (the processor appends them), which text never
produces, so the default "last 256 ids" action tokens work here as they do on the real model.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import torch

from annotate.hyt.modality import MODALITY_TOKENS
from annotate.hyt.shards import OPTIONAL_TEXT, ShardReader

SPECIAL_TOKENS = ("<pad>", "<eos>", "<bos>", "<unk>")


def dataset_texts(root: str | Path) -> list[str]:
    """The distinct task prompts, gripper texts and thoughts of a dataset (a tokenizer corpus)."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    reader = ShardReader(root, images=False)
    columns = ["task_prompt", "thought"] + ([OPTIONAL_TEXT] if reader.has_gripper_text else [])
    seen: set[str] = set()
    for path in reader.files:
        table = pq.read_table(path, columns=columns)
        for name in columns:
            seen.update(v for v in pc.unique(table.column(name)).to_pylist() if v)
    return sorted(seen)


def train_tokenizer(texts: Iterable[str], vocab_size: int = 512) -> Any:
    """A byte-level BPE tokenizer (transformers wrapper) trained on `texts`: any text encodes."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    corpus = list(texts) + list(MODALITY_TOKENS.values()) + ["\n"]
    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(vocab_size=vocab_size, special_tokens=list(SPECIAL_TOKENS),
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet(), show_progress=False)
    tok.train_from_iterator(corpus, trainer)
    return PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="<pad>", eos_token="<eos>", bos_token="<bos>",
                                   unk_token="<unk>")


def image_processor(image_size: int = 32, patch_size: int = 8) -> Any:
    """A SigLIP image processor resizing to `image_size`, with PaliGemma's image_seq_length."""
    try:
        from transformers import SiglipImageProcessorPil as Processor
    except ImportError:  # older transformers: one class
        from transformers import SiglipImageProcessor as Processor
    proc = Processor(size={"height": image_size, "width": image_size}, image_mean=[0.5] * 3, image_std=[0.5] * 3)
    proc.image_seq_length = (image_size // patch_size) ** 2
    return proc


def tiny_processor(texts: Iterable[str], image_size: int = 32, patch_size: int = 8, vocab_size: int = 512) -> Any:
    """A PaliGemmaProcessor around a tokenizer trained on `texts` (see dataset_texts)."""
    from transformers import PaliGemmaProcessor

    return PaliGemmaProcessor(image_processor=image_processor(image_size, patch_size),
                              tokenizer=train_tokenizer(texts, vocab_size))


def tiny_paligemma(processor: Any, image_size: int = 32, patch_size: int = 8, hidden_size: int = 64,
                   layers: int = 2, seed: int = 0) -> Any:
    """A random PaliGemma-2-style model sized to the processor's tokenizer (including added tokens)."""
    from transformers import Gemma2Config, PaliGemmaConfig, PaliGemmaForConditionalGeneration, SiglipVisionConfig

    vocab = len(processor.tokenizer)
    heads = 2
    vision = SiglipVisionConfig(hidden_size=32, intermediate_size=64, num_hidden_layers=1, num_attention_heads=2,
                                image_size=image_size, patch_size=patch_size, vision_use_head=False)
    text = Gemma2Config(vocab_size=vocab, hidden_size=hidden_size, intermediate_size=2 * hidden_size,
                        num_hidden_layers=layers, num_attention_heads=heads, num_key_value_heads=1,
                        head_dim=hidden_size // heads, query_pre_attn_scalar=hidden_size // heads,
                        sliding_window=256, max_position_embeddings=1024,
                        pad_token_id=processor.tokenizer.pad_token_id, eos_token_id=processor.tokenizer.eos_token_id,
                        bos_token_id=processor.tokenizer.bos_token_id)
    config = PaliGemmaConfig(vision_config=vision.to_dict(), text_config=text.to_dict(),
                             image_token_index=processor.image_token_id, vocab_size=vocab,
                             projection_dim=hidden_size, hidden_size=hidden_size)
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        model = PaliGemmaForConditionalGeneration(config)
    model.generation_config.pad_token_id = processor.tokenizer.pad_token_id
    model.generation_config.eos_token_id = processor.tokenizer.eos_token_id
    return model
