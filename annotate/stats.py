"""Feature statistics in LeRobot's meta/stats.json form, computed in one streaming pass.

min / max / mean / std / count are exact; quantiles (q01 ... q99, which the HyT action tokenizer
bins between) come from a fine fixed-range histogram per dimension, so memory stays flat in the
number of episodes. The range is known before the pass because every staged episode records its
own min and max.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
HIST_BINS = 8192


def episode_stats(values: np.ndarray) -> dict[str, list[float]]:
    """min / max / mean / std / count of a (T, D) or (T,) array, per dimension."""
    v = np.asarray(values, dtype=np.float64)
    v = v.reshape(len(v), -1)
    return {
        "min": v.min(axis=0).tolist(),
        "max": v.max(axis=0).tolist(),
        "mean": v.mean(axis=0).tolist(),
        "std": v.std(axis=0).tolist(),
        "count": [int(len(v))],
    }


@dataclass
class RunningStats:
    """Accumulates a (T, D) feature over episodes.

    With bounds (`lo` / `hi`, which every value must lie within) it also keeps the histogram that
    yields quantiles; without them (dims given instead) only the exact moments."""

    lo: np.ndarray | None = None
    hi: np.ndarray | None = None
    dims: int = 1
    n: int = 0
    total: np.ndarray = field(init=False)
    total_sq: np.ndarray = field(init=False)
    vmin: np.ndarray = field(init=False)
    vmax: np.ndarray = field(init=False)
    hist: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        if self.lo is not None:
            self.lo = np.asarray(self.lo, dtype=np.float64)
            self.hi = np.asarray(self.hi, dtype=np.float64)
            self.dims = self.lo.shape[0]
        d = self.dims
        self.total = np.zeros(d)
        self.total_sq = np.zeros(d)
        self.vmin = np.full(d, np.inf)
        self.vmax = np.full(d, -np.inf)
        self.hist = np.zeros((d, HIST_BINS if self.lo is not None else 0), dtype=np.int64)

    def add(self, values: np.ndarray) -> None:
        v = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
        self.n += len(v)
        self.total += v.sum(axis=0)
        self.total_sq += np.square(v).sum(axis=0)
        self.vmin = np.minimum(self.vmin, v.min(axis=0))
        self.vmax = np.maximum(self.vmax, v.max(axis=0))
        if self.lo is None:
            return
        span = np.where(self.hi > self.lo, self.hi - self.lo, 1.0)
        idx = np.clip(((v - self.lo) / span * HIST_BINS).astype(np.int64), 0, HIST_BINS - 1)
        for dim in range(v.shape[1]):
            self.hist[dim] += np.bincount(idx[:, dim], minlength=HIST_BINS)

    def quantile(self, q: float) -> np.ndarray:
        out = np.empty(self.lo.shape[0])
        for dim in range(self.lo.shape[0]):
            lo, hi = self.lo[dim], self.hi[dim]
            if hi <= lo:
                out[dim] = lo
                continue
            cdf = np.cumsum(self.hist[dim])
            target = q * cdf[-1]
            b = int(np.searchsorted(cdf, target, side="left"))
            below = cdf[b - 1] if b > 0 else 0
            frac = (target - below) / max(self.hist[dim, b], 1)
            width = (hi - lo) / HIST_BINS
            out[dim] = lo + (b + frac) * width
        return np.clip(out, self.vmin, self.vmax)

    def to_json(self) -> dict[str, list[float]]:
        mean = self.total / max(self.n, 1)
        var = np.maximum(self.total_sq / max(self.n, 1) - mean**2, 0.0)
        out = {
            "min": self.vmin.tolist(),
            "max": self.vmax.tolist(),
            "mean": mean.tolist(),
            "std": np.sqrt(var).tolist(),
            "count": [int(self.n)],
        }
        for q in QUANTILES if self.lo is not None else ():
            out[f"q{round(q * 100):02d}"] = self.quantile(q).tolist()
        return out
