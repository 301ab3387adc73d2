"""Continuous actions <-> 256 discrete bins per dimension <-> token ids of the language model.

The paper (after OpenVLA) predicts each action dimension as one of 256 tokens. Binning:

- delta dimensions (dpos, drot): 256 uniform bins between the dataset's per-dimension q01 and q99
  (meta/stats.json). Clipping at the 1 % / 99 % quantiles spends the bins where the data is,
  instead of on a few outliers; a value outside the range is clipped to it. A bin decodes to its
  centre, so a value inside the range comes back within half a bin width.
- the gripper (absolute, the last dimension by default): 256 levels spanning its full range
  [min, max], both ends included. Quantiles are wrong for it: a gripper that is closed on 2 % of
  the steps would have its closed value clipped away. With the ends as levels, a binary vacuum
  (-1 / 1 in ClevrSkills) round-trips exactly and anything between comes back within half a
  level step.
- a dimension whose range is empty (q01 == q99, e.g. ClevrSkills' unused rotations) maps every
  value to bin 0, which decodes to that constant.

Bins become token ids through an `ActionVocabulary`: either the last 256 ids of the model's
vocabulary (OpenVLA's choice; for PaliGemma those are rarely used <loc>/<seg> tokens), or 256
tokens `<action_000>` ... `<action_255>` added to the tokenizer (the model's embeddings must then
be resized to len(tokenizer)).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

N_BINS = 256
ADDED_TOKEN = "<action_{:03d}>"
TokenMode = Literal["last", "added"]


def _stat(stats: Mapping[str, Any], feature: str, key: str, where: str, dims: int | None) -> np.ndarray:
    try:
        values = stats[feature][key]
    except KeyError:
        have = sorted(stats.get(feature, {})) if isinstance(stats.get(feature), Mapping) else None
        raise ValueError(
            f"{where}: no '{feature}' -> '{key}' entry (have: {have if have is not None else sorted(stats)}); "
            "the action tokenizer bins between per-dimension q01 / q99 and the gripper's min / max. "
            "Re-annotate the dataset with this version of hyt-annotate (it writes them), or build "
            "ActionTokenizer(low=..., high=...) yourself"
        ) from None
    arr = np.asarray(values, dtype=np.float64).reshape(-1)
    if dims is not None and arr.shape[0] != dims:
        raise ValueError(f"{where}: '{feature}' -> '{key}' has {arr.shape[0]} values, expected {dims}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{where}: '{feature}' -> '{key}' holds non-finite values {arr.tolist()}")
    return arr


@dataclass(frozen=True)
class ActionTokenizer:
    """Per-dimension uniform binning of actions (pure numpy; no language model needed).

    `low` / `high` are the binning range per dimension (q01 / q99 for deltas, min / max for
    absolute dimensions); `absolute[d]` says which scheme dimension d uses.
    """

    low: np.ndarray
    high: np.ndarray
    absolute: tuple[bool, ...]
    n_bins: int = N_BINS
    names: tuple[str, ...] = ()
    width: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        low = np.asarray(self.low, dtype=np.float64).reshape(-1)
        high = np.asarray(self.high, dtype=np.float64).reshape(-1)
        if low.shape != high.shape or len(self.absolute) != low.shape[0]:
            raise ValueError(f"low {low.shape}, high {high.shape} and absolute ({len(self.absolute)}) must have one entry per action dimension")
        if np.any(high < low):
            raise ValueError(f"binning range is inverted in dimension(s) {np.flatnonzero(high < low).tolist()}: low {low.tolist()}, high {high.tolist()}")
        if self.n_bins < 2:
            raise ValueError(f"n_bins must be at least 2, got {self.n_bins}")
        absolute = np.asarray(self.absolute, dtype=bool)
        steps = np.where(absolute, self.n_bins - 1, self.n_bins)
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)
        object.__setattr__(self, "absolute", tuple(bool(a) for a in absolute))
        object.__setattr__(self, "width", (high - low) / steps)

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_stats(
        cls,
        stats: Mapping[str, Any],
        absolute_dims: Sequence[int] = (-1,),
        n_bins: int = N_BINS,
        names: Sequence[str] = (),
        where: str = "meta/stats.json",
    ) -> ActionTokenizer:
        """From a LeRobot stats dict: q01 / q99 for delta dimensions, min / max for absolute ones."""
        q01 = _stat(stats, "action", "q01", where, None)
        dims = q01.shape[0]
        q99 = _stat(stats, "action", "q99", where, dims)
        vmin = _stat(stats, "action", "min", where, dims)
        vmax = _stat(stats, "action", "max", where, dims)
        absolute = np.zeros(dims, dtype=bool)
        for d in absolute_dims:
            if not -dims <= d < dims:
                raise ValueError(f"absolute dimension {d} is out of range for {dims}-d actions")
            absolute[d] = True
        low = np.where(absolute, vmin, q01)
        high = np.where(absolute, vmax, q99)
        return cls(low=low, high=high, absolute=tuple(absolute.tolist()), n_bins=n_bins, names=tuple(names))

    @classmethod
    def from_dataset(cls, root: str | Path, absolute_dims: Sequence[int] = (-1,), n_bins: int = N_BINS) -> ActionTokenizer:
        """From a dataset folder's meta/stats.json (and the action names in meta/info.json)."""
        root = Path(root)
        stats_path = root / "meta" / "stats.json"
        if not stats_path.exists():
            raise FileNotFoundError(
                f"{stats_path} is missing: the action tokenizer needs the dataset's action quantiles. "
                f"Is {root} a dataset written by `annotate`? Re-run the annotation to write it."
            )
        stats = json.loads(stats_path.read_text())
        names: list[str] = []
        info_path = root / "meta" / "info.json"
        if info_path.exists():
            names = json.loads(info_path.read_text()).get("features", {}).get("action", {}).get("names") or []
        return cls.from_stats(stats, absolute_dims, n_bins, names, where=str(stats_path))

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able description, to save next to a checkpoint so inference decodes the same way."""
        return {"low": self.low.tolist(), "high": self.high.tolist(), "absolute": list(self.absolute),
                "n_bins": self.n_bins, "names": list(self.names)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ActionTokenizer:
        return cls(low=np.asarray(d["low"]), high=np.asarray(d["high"]), absolute=tuple(d["absolute"]),
                   n_bins=int(d["n_bins"]), names=tuple(d.get("names", ())))

    # ------------------------------------------------------------------ binning

    @property
    def dims(self) -> int:
        return self.low.shape[0]

    @property
    def bin_width(self) -> np.ndarray:
        """Per dimension: the bin width (deltas) or the level step (absolute dims); 0 if constant."""
        return self.width

    def encode(self, actions: np.ndarray) -> np.ndarray:
        """Continuous actions (..., D) -> bin indices (..., D) in [0, n_bins)."""
        a = np.asarray(actions, dtype=np.float64)
        if a.shape[-1] != self.dims:
            raise ValueError(f"actions have {a.shape[-1]} dimensions, the tokenizer {self.dims}")
        if not np.all(np.isfinite(a)):
            raise ValueError("actions contain NaN or inf; they cannot be binned")
        safe = np.where(self.width > 0, self.width, 1.0)
        pos = (np.clip(a, self.low, self.high) - self.low) / safe
        absolute = np.asarray(self.absolute)
        bins = np.where(absolute, np.rint(pos), np.floor(pos))
        bins = np.where(self.width > 0, bins, 0)
        return np.clip(bins, 0, self.n_bins - 1).astype(np.int64)

    def decode(self, bins: np.ndarray) -> np.ndarray:
        """Bin indices (..., D) -> continuous actions (..., D): bin centres, or levels for absolute dims."""
        b = np.asarray(bins)
        if b.shape[-1] != self.dims:
            raise ValueError(f"bins have {b.shape[-1]} dimensions, the tokenizer {self.dims}")
        if b.size and (b.min() < 0 or b.max() >= self.n_bins):
            raise ValueError(f"bin indices must lie in [0, {self.n_bins}), got [{b.min()}, {b.max()}]")
        offset = np.where(np.asarray(self.absolute), 0.0, 0.5)
        return (self.low + (b.astype(np.float64) + offset) * self.width).astype(np.float32)


@dataclass(frozen=True)
class ActionVocabulary:
    """Which token id stands for each bin, and back."""

    token_ids: np.ndarray  # (n_bins,) int64: token_ids[bin]
    mode: TokenMode
    _bin_of: np.ndarray = field(init=False, repr=False)  # id -> bin, -1 for non-action ids

    def __post_init__(self) -> None:
        ids = np.asarray(self.token_ids, dtype=np.int64)
        if ids.ndim != 1 or len(np.unique(ids)) != len(ids) or ids.min() < 0:
            raise ValueError("action token ids must be distinct non-negative integers")
        lookup = np.full(int(ids.max()) + 1, -1, dtype=np.int64)
        lookup[ids] = np.arange(len(ids))
        object.__setattr__(self, "token_ids", ids)
        object.__setattr__(self, "_bin_of", lookup)

    @classmethod
    def last_ids(cls, vocab_size: int, n_bins: int = N_BINS) -> ActionVocabulary:
        """Bins on the last `n_bins` ids of a vocabulary of `vocab_size` (OpenVLA style)."""
        if vocab_size <= n_bins:
            raise ValueError(f"a vocabulary of {vocab_size} ids cannot give its last {n_bins} to actions")
        return cls(np.arange(vocab_size - n_bins, vocab_size, dtype=np.int64), "last")

    @classmethod
    def added_tokens(cls, tokenizer: Any, n_bins: int = N_BINS) -> ActionVocabulary:
        """Bins on tokens <action_000> ... added to `tokenizer` (in place, idempotent).

        The model's input and output embeddings must cover len(tokenizer) afterwards
        (`model.resize_token_embeddings(len(tokenizer))`; `annotate.hyt.tiny` does it).
        """
        names = [ADDED_TOKEN.format(i) for i in range(n_bins)]
        missing = [n for n in names if n not in tokenizer.get_vocab()]
        if missing:
            tokenizer.add_tokens(missing, special_tokens=True)
        return cls(np.asarray(tokenizer.convert_tokens_to_ids(names), dtype=np.int64), "added")

    @classmethod
    def for_tokenizer(cls, tokenizer: Any, mode: TokenMode = "last", vocab_size: int | None = None,
                      n_bins: int = N_BINS) -> ActionVocabulary:
        """The vocabulary of a tokenizer: mode 'last' (vocab_size defaults to len(tokenizer)) or 'added'."""
        if mode == "last":
            return cls.last_ids(vocab_size if vocab_size is not None else len(tokenizer), n_bins)
        if mode == "added":
            return cls.added_tokens(tokenizer, n_bins)
        raise ValueError(f"action token mode must be 'last' or 'added', got {mode!r}")

    @property
    def n_bins(self) -> int:
        return len(self.token_ids)

    def ids(self, bins: np.ndarray) -> np.ndarray:
        """Bin indices -> token ids."""
        return self.token_ids[np.asarray(bins, dtype=np.int64)]

    def is_action(self, ids: np.ndarray) -> np.ndarray:
        """Which of `ids` are action tokens."""
        ids = np.asarray(ids, dtype=np.int64)
        inside = (ids >= 0) & (ids < len(self._bin_of))
        out = np.zeros(ids.shape, dtype=bool)
        out[inside] = self._bin_of[ids[inside]] >= 0
        return out

    def bins(self, ids: np.ndarray) -> np.ndarray:
        """Token ids -> bin indices; every id must be an action token."""
        ids = np.asarray(ids, dtype=np.int64)
        ok = self.is_action(ids)
        if not ok.all():
            raise ValueError(f"token ids {ids[~ok].tolist()} are not action tokens")
        return self._bin_of[ids]
