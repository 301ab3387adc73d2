"""A content-addressed, on-disk cache of model answers, safe for many workers and for crashes.

The key is a SHA-256 of everything that decides the answer under greedy decoding: the model id,
the conversation, the answer schema and the sampling parameters (not the backend: the same model
served by vLLM or by an HTTP server answers the same prompt, and a cache filled on a GPU box should
serve a CPU rerun). Each entry is one JSON file under <root>/<key[:2]>/<key>.json, written to a
unique temporary name and renamed into place: a reader sees a whole entry or none, two workers
writing the same key store the same answer (the last rename wins), and a killed process leaves at
most a stray temporary file, which is ignored. Entries are not fsynced (that cost ~6 ms per answer,
more than the rest of the planner): after a killed process the kernel still writes them out, and
after a power loss a truncated entry fails to parse or to match its key, reads as a miss, and is
asked again.
"""

from __future__ import annotations

import hashlib
import json
import os
import uuid
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from annotate.plan.llm.types import ChatRequest

CACHE_FORMAT = 1


def request_key(model: str, request: ChatRequest) -> str:
    blob = json.dumps(
        {"format": CACHE_FORMAT, "model": model, "messages": request.messages_json(),
         "schema": request.schema, "sampling": request.sampling.to_json()},
        sort_keys=True, ensure_ascii=False, separators=(",", ":"),
    )
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class CachedAnswer:
    text: str
    backend: str


class ResponseCache:
    """Model answers by request key. Picklable (it is only a folder), so worker processes share it."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root).expanduser()

    def __repr__(self) -> str:
        return f"ResponseCache({str(self.root)!r})"

    def _path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.json"

    def get(self, key: str) -> CachedAnswer | None:
        try:
            with open(self._path(key), encoding="utf-8") as f:
                entry = json.load(f)
        except (FileNotFoundError, NotADirectoryError):
            return None
        except (OSError, ValueError):
            return None  # damaged: treated as a miss and overwritten by the next answer
        if not isinstance(entry, dict) or entry.get("key") != key or not isinstance(entry.get("text"), str):
            return None
        return CachedAnswer(entry["text"], str(entry.get("backend", "")))

    def put(self, key: str, model: str, request: ChatRequest, text: str, backend: str) -> None:
        path = self._path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        entry: dict[str, Any] = {
            "key": key, "format": CACHE_FORMAT, "model": model, "backend": backend,
            "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "sampling": request.sampling.to_json(), "messages": request.messages_json(), "text": text,
        }
        tmp = path.parent / f".{key}.{os.getpid()}.{uuid.uuid4().hex}.tmp"
        try:
            with open(tmp, "w", encoding="utf-8") as f:
                json.dump(entry, f, ensure_ascii=False)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)

    def __len__(self) -> int:
        if not self.root.is_dir():
            return 0
        return sum(1 for _ in self.root.glob("??/*.json"))
