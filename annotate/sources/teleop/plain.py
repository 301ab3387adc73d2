"""Plain per-episode recordings, the way a lab writes them before any dataset tooling.

A folder holds one file per episode (CSV or Parquet: a timestamp, the end-effector position,
its orientation as roll/pitch/yaw or a quaternion, the gripper opening, any other columns) and
an episodes file naming each episode's file and task:

    episodes.jsonl   {"file": "ep_000.csv", "task": "place the banana in the green bowl", "video": "ep_000.mp4"}
    episodes.csv     file,task[,video]          (episodes.json: a list of such objects)

`video` is optional: an mp4 whose frame i shows recording row i. Column types are unified over
all episode files when the episodes are listed (an integer column that is fractional in another
file becomes float64; anything else that differs becomes a string), so every episode writes the
same schema.
"""

from __future__ import annotations

import csv
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from annotate.episode import EpisodeError
from annotate.sources.teleop.layout import PLAIN, Camera, InputLayout, LayoutError

EPISODES_FILES = ("episodes.jsonl", "episodes.json", "episodes.csv")
FILE_KEYS = ("file", "path", "episode")
TASK_KEYS = ("task", "instruction", "language_instruction")
SUFFIXES = (".csv", ".parquet", ".pq")


@dataclass(frozen=True)
class PlainEpisode:
    key: str  # the file's path relative to the input folder
    file: Path
    task: str
    video: Path | None


def find_episodes_file(root: Path) -> Path | None:
    for name in EPISODES_FILES:
        if (root / name).is_file():
            return root / name
    return None


def _records(path: Path) -> list[dict[str, Any]]:
    text = path.read_text()
    if path.suffix == ".jsonl":
        out = []
        for n, line in enumerate(text.splitlines(), 1):
            if line.strip():
                try:
                    out.append(json.loads(line))
                except json.JSONDecodeError as exc:
                    raise LayoutError(f"{path}: line {n} is not JSON ({exc})") from None
        return out
    if path.suffix == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise LayoutError(f"{path}: invalid JSON ({exc})") from None
        if not isinstance(data, list):
            raise LayoutError(f"{path}: expected a list of {{file, task}} objects")
        return data
    return list(csv.DictReader(text.splitlines()))


def _pick(record: dict[str, Any], keys: tuple[str, ...]) -> Any:
    for k in keys:
        if record.get(k) not in (None, ""):
            return record[k]
    return None


def read_episodes_file(root: Path) -> tuple[list[PlainEpisode], list[dict[str, str]]]:
    """The episodes the episodes file names, and listing rejects (missing file, no task)."""
    path = find_episodes_file(root)
    if path is None:
        raise LayoutError(f"{root}: no episodes file ({', '.join(EPISODES_FILES)})")
    episodes: list[PlainEpisode] = []
    rejects: list[dict[str, str]] = []
    seen: set[str] = set()
    for n, rec in enumerate(_records(path), 1):
        if not isinstance(rec, dict):
            raise LayoutError(f"{path}: record {n} is not an object")
        rel, task = _pick(rec, FILE_KEYS), _pick(rec, TASK_KEYS)
        if rel is None:
            raise LayoutError(f"{path}: record {n} names no episode file (expected one of {FILE_KEYS}); fields found: {sorted(rec)}")
        file = root / str(rel)
        key = Path(str(rel)).as_posix()
        if key in seen:
            raise LayoutError(f"{path}: episode file {key} is listed twice")
        seen.add(key)
        if task is None:
            rejects.append({"episode": key, "file": str(path), "reason": f"record {n} has no task (expected one of {TASK_KEYS})"})
            continue
        if file.suffix.lower() not in SUFFIXES:
            rejects.append({"episode": key, "file": str(file), "reason": f"not a CSV or Parquet file ({', '.join(SUFFIXES)})"})
            continue
        if not file.is_file():
            rejects.append({"episode": key, "file": str(file), "reason": "missing file"})
            continue
        video = rec.get("video")
        episodes.append(PlainEpisode(key, file, str(task), root / str(video) if video else None))
    return episodes, rejects


def file_schema(path: Path) -> pa.Schema:
    """The columns and types of one recording (CSV: inferred from its first block)."""
    if path.suffix.lower() == ".csv":
        # Inferred from the first block only: an integer column there may hold fractions later, so
        # CSV integers are read as float64 throughout.
        with pacsv.open_csv(path) as reader:
            schema = reader.schema
        return pa.schema([pa.field(f.name, pa.float64() if pa.types.is_integer(f.type) else f.type) for f in schema])
    return pq.read_schema(path).remove_metadata()


def _unify(a: pa.DataType, b: pa.DataType) -> pa.DataType:
    if a.equals(b):
        return a
    numeric = (pa.types.is_integer, pa.types.is_floating)
    if any(f(a) for f in numeric) and any(f(b) for f in numeric):
        return pa.float64()
    return pa.string()


def open_layout(root: Path, episodes: list[PlainEpisode]) -> tuple[InputLayout, list[dict[str, str]]]:
    """The unified schema of all episode files; unreadable files become listing rejects."""
    types: dict[str, pa.DataType] = {}
    order: list[str] = []
    present: dict[str, int] = {}
    rejects: list[dict[str, str]] = []
    readable = 0
    for ep in episodes:
        try:
            schema = file_schema(ep.file)
        except Exception as exc:
            rejects.append({"episode": ep.key, "file": str(ep.file), "reason": f"unreadable ({type(exc).__name__}: {exc})"})
            continue
        readable += 1
        for f in schema:
            if f.name not in types:
                types[f.name] = f.type
                order.append(f.name)
            else:
                types[f.name] = _unify(types[f.name], f.type)
            present[f.name] = present.get(f.name, 0) + 1
    schema = pa.schema([pa.field(n, types[n]) for n in order])
    common = tuple(n for n in order if present[n] == readable)
    with_video = [ep for ep in episodes if ep.video is not None]
    cameras: tuple[Camera, ...] = ()
    if with_video:
        from annotate.video import decode_frames

        first = None
        if with_video[0].video.exists():
            frames = decode_frames(with_video[0].video)
            first = next(frames, None)
            frames.close()
        if first is not None:
            cameras = (Camera("video", "video", (int(first.shape[0]), int(first.shape[1]), 3)),)
    return InputLayout(kind=PLAIN, root=root, schema=schema, names={}, cameras=cameras, common=common), rejects


def read_table(layout: InputLayout, ep: PlainEpisode) -> pa.Table:
    """One recording, its columns cast to the unified types."""
    try:
        if ep.file.suffix.lower() == ".csv":
            table = pacsv.read_csv(ep.file)
        else:
            table = pq.read_table(ep.file)
    except Exception as exc:
        raise EpisodeError(ep.file, f"unreadable ({type(exc).__name__}: {exc})") from None
    arrays, fields = [], []
    for name in table.column_names:
        want = layout.schema.field(name).type if name in layout.schema.names else table.schema.field(name).type
        col = table.column(name)
        if not col.type.equals(want):
            try:
                col = col.cast(want)
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
                raise EpisodeError(ep.file, f"column {name} cannot be read as {want} like in the other episodes ({exc})") from None
        arrays.append(col)
        fields.append(pa.field(name, want))
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields))


def signature(ep: PlainEpisode) -> str:
    h = hashlib.sha1(repr((ep.key, ep.task)).encode())
    for path in (ep.file, ep.video):
        if path is None:
            continue
        try:
            st = path.stat()
            h.update(f"{path.name}:{st.st_size}:{st.st_mtime_ns};".encode())
        except FileNotFoundError:
            h.update(f"{path.name}:-;".encode())
    return h.hexdigest()[:16]


def fingerprint(ep: PlainEpisode) -> str:
    h = hashlib.blake2b(digest_size=16)
    for path in (ep.file, ep.video):
        if path is not None and path.exists():
            h.update(path.read_bytes())
    return h.hexdigest()
