"""Per-item overhead of an executor: a no-op unit of work mapped over N items, with the chunk size
each executor picks for N (and with one item per task, the old Ray way), after a warm-up map.
Prints ms per item; the unit's own cost is ~0, so this is what an episode pays for travelling.
Run: .venv/bin/python benchmarks/bench_task_overhead.py [--items 240] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from annotate.executors.factory import make_executor  # noqa: E402
from annotate.executors.base import chunk_size, map_unordered  # noqa: E402


def noop(item: int, ctx: object) -> int:
    return item


def per_item_ms(ex, items: list[int], chunk: int) -> float:  # type: ignore[no-untyped-def]
    ctx = ex.context({"shared": list(range(1000))})
    t = time.perf_counter()
    got = sorted(r for _, r in map_unordered(ex, noop, items, ctx, chunk=chunk, window=getattr(ex, "window", None)))
    assert got == items
    return (time.perf_counter() - t) / len(items) * 1000


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--items", type=int, default=240)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    items = list(range(args.items))
    print(f"{args.items} no-op items, {args.workers} workers, load average {os.getloadavg()[0]:.2f}")
    for kind in ("local", "ray"):
        ex = make_executor(kind, args.workers)
        with ex:
            chunk = chunk_size(len(items), ex.workers)
            per_item_ms(ex, items[: 4 * args.workers], 1)  # warm: every worker has imported and loaded
            one = per_item_ms(ex, items, 1)
            picked = per_item_ms(ex, items, chunk)
        print(f"{kind:6s} one item per task: {one:6.2f} ms/item   chunks of {chunk:3d} (this executor's pick): {picked:6.2f} ms/item")


if __name__ == "__main__":
    main()
