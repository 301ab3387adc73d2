"""Where units of work run: inline, a local process pool, or Ray (see base.py)."""

from annotate.executors.base import (DEFAULT_MAX_RETRIES, KINDS, Context, Executor, WorkerDied, chunk_for, chunk_size,
                                     make_executor, map_unordered)

__all__ = ["DEFAULT_MAX_RETRIES", "KINDS", "Context", "Executor", "WorkerDied", "chunk_for", "chunk_size", "make_executor",
           "map_unordered"]
