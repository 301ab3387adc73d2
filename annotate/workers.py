"""Kept importable for older imports: the worker pool now lives in `annotate.executors.local`."""

from annotate.executors.local import DEFAULT_MAX_WORKER_MB, limit_memory, out_of_memory_reason

__all__ = ["DEFAULT_MAX_WORKER_MB", "limit_memory", "out_of_memory_reason"]
