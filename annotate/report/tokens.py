"""Thought length in tokens, as HyT's tokenizer counts them, or a stated approximation.

HyT tokenizes thoughts with PaliGemma's processor (a SentencePiece model of 257k pieces; see
annotate/hyt). Its weights are not bundled and never downloaded, so `--tokenizer PATH` loads a
local Hugging Face tokenizer folder; without it the report counts word pieces (runs of letters,
runs of digits, each punctuation mark), which for short English labels is close to what a large
SentencePiece vocabulary yields, and says so on the page.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

_PIECES = re.compile(r"[A-Za-z]+|\d+|[^\sA-Za-z\d]")
APPROXIMATION = "word pieces (letters, digits, each punctuation mark): no --tokenizer was given"


class TokenizerError(Exception):
    """--tokenizer does not name a usable local tokenizer; the message says what to pass."""


def word_pieces(text: str) -> int:
    return len(_PIECES.findall(text))


def token_counter(path: Path | None) -> tuple[Callable[[str], int], str]:
    """A function text -> token count, and a sentence naming what it counts."""
    if path is None:
        return word_pieces, APPROXIMATION
    if not path.is_dir():
        raise TokenizerError(f"--tokenizer {path}: not a folder; give a local Hugging Face tokenizer folder "
                             f"(tokenizer.json / tokenizer.model), e.g. a downloaded google/paligemma-3b-pt-224")
    try:
        from transformers import AutoTokenizer
    except ImportError:
        raise TokenizerError("--tokenizer needs transformers: pip install 'hyt-annotate[hyt]'") from None
    try:
        tokenizer = AutoTokenizer.from_pretrained(str(path), local_files_only=True)
    except Exception as exc:  # transformers raises OSError / ValueError / its own errors for a bad folder
        raise TokenizerError(f"--tokenizer {path}: cannot load a tokenizer from it ({type(exc).__name__}: {exc})") from None

    def count(text: str) -> int:
        return len(tokenizer(text, add_special_tokens=False)["input_ids"])

    return count, f"the tokenizer in {path} ({type(tokenizer).__name__})"
