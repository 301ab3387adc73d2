"""LeRobot datasets, v3.0 and v2.1, read with pyarrow alone (no dependency on lerobot).

v3.0: meta/info.json, meta/episodes/chunk-NNN/file-NNN.parquet (one row per episode: tasks,
length, data/chunk_index, data/file_index, dataset_from_index, dataset_to_index and, per video
key, videos/<key>/chunk_index, file_index, from_timestamp), data/chunk-NNN/file-NNN.parquet
(many episodes per file, in order) and videos/<key>/chunk-NNN/file-NNN.mp4 (episodes back to
back). v2.1: meta/episodes.jsonl ({episode_index, tasks, length}), one Parquet file per episode
at info.json's data_path and one mp4 per episode and camera at its video_path. Paths always come
from info.json's templates, as lerobot resolves them.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from annotate.episode import EpisodeError
from annotate.sources.teleop.layout import LEROBOT_V21, LEROBOT_V30, Camera, InputLayout, LayoutError

EPISODES_V21 = "meta/episodes.jsonl"


@dataclass(frozen=True)
class LeRobotEpisode:
    index: int
    tasks: tuple[str, ...]
    length: int
    data_file: Path
    row_offset: int  # first row of the episode inside data_file
    videos: tuple[tuple[str, Path, float], ...]  # (video key, mp4, from_timestamp)


def _entry_names(feature: dict[str, Any]) -> list[str] | None:
    names = feature.get("names")
    if isinstance(names, dict) and len(names) == 1:
        names = next(iter(names.values()))
    if isinstance(names, list) and all(isinstance(n, str) for n in names):
        return names
    return None


def _image_shape(feature: dict[str, Any]) -> tuple[int, int, int]:
    """(height, width, channels) of an image / video feature, whichever order it declares."""
    vinfo = feature.get("info") or feature.get("video_info") or {}
    if "video.height" in vinfo and "video.width" in vinfo:
        return int(vinfo["video.height"]), int(vinfo["video.width"]), int(vinfo.get("video.channels", 3))
    shape = [int(s) for s in feature.get("shape", [])]
    names = feature.get("names") or []
    if len(shape) == 3 and len(names) == 3:
        order = {str(n).lower()[:1]: s for n, s in zip(names, shape)}  # h / w / c
        if {"h", "w", "c"} <= order.keys():
            return order["h"], order["w"], order["c"]
    if len(shape) == 3:
        return (shape[0], shape[1], shape[2]) if shape[2] in (1, 3, 4) else (shape[1], shape[2], shape[0])
    raise ValueError(f"cannot tell the image size from {feature}")


def read_info(root: Path) -> dict[str, Any]:
    path = root / "meta" / "info.json"
    try:
        info = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise LayoutError(f"{path}: cannot read ({exc})") from None
    for key in ("fps", "features", "data_path"):
        if key not in info:
            raise LayoutError(f"{path}: no '{key}' (not a LeRobot dataset?)")
    return info


def open_layout(root: Path, kind: str) -> InputLayout:
    info = read_info(root)
    features = info["features"]
    cameras = []
    for key, feat in features.items():
        if feat.get("dtype") in ("image", "video"):
            try:
                cameras.append(Camera(key, feat["dtype"], _image_shape(feat)))
            except ValueError as exc:
                raise LayoutError(f"{root / 'meta/info.json'}: feature {key}: {exc}") from None
    files = sorted((root / "data").glob("chunk-*/*.parquet"))
    if not files:
        raise LayoutError(f"{root / 'data'}: no Parquet data files (info.json data_path is {info['data_path']!r})")
    schema = pq.read_schema(files[0])
    schema = pa.schema([f for f in schema], metadata=None)
    names = {k: _entry_names(f) for k, f in features.items()}
    sizes = {k: int(f["shape"][0]) for k, f in features.items()
             if f.get("dtype") not in ("image", "video", "string") and len(f.get("shape", [])) == 1 and f["shape"][0] > 1}
    return InputLayout(kind=kind, root=root, schema=schema, names=names, cameras=tuple(cameras),
                       fps=float(info["fps"]), robot_type=str(info.get("robot_type") or "unknown"), info=info,
                       vector_sizes=sizes)


@lru_cache(maxsize=8)
def _episodes_cached(root: str, kind: str, stamp: tuple[int, int]) -> tuple[LeRobotEpisode, ...]:
    return tuple(_read_episodes(Path(root), kind))


def episodes(layout: InputLayout) -> tuple[LeRobotEpisode, ...]:
    """Every episode of the dataset, from its episode metadata (cached per process)."""
    meta = layout.root / ("meta/episodes" if layout.kind == LEROBOT_V30 else EPISODES_V21)
    st = meta.stat() if meta.exists() else None
    stamp = (st.st_mtime_ns, st.st_size) if st else (0, 0)
    return _episodes_cached(str(layout.root), layout.kind, stamp)


def _read_episodes(root: Path, kind: str) -> list[LeRobotEpisode]:
    info = read_info(root)
    video_keys = [k for k, f in info["features"].items() if f.get("dtype") == "video"]
    if kind == LEROBOT_V30:
        return _episodes_v30(root, info, video_keys)
    return _episodes_v21(root, info, video_keys)


def _episodes_v30(root: Path, info: dict[str, Any], video_keys: list[str]) -> list[LeRobotEpisode]:
    paths = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not paths:
        raise LayoutError(f"{root / 'meta/episodes'}: no episode metadata files (chunk-NNN/file-NNN.parquet)")
    wanted = ["episode_index", "tasks", "length", "data/chunk_index", "data/file_index", "dataset_from_index"]
    for key in video_keys:
        wanted += [f"videos/{key}/chunk_index", f"videos/{key}/file_index", f"videos/{key}/from_timestamp"]
    rows: list[dict[str, Any]] = []
    for p in paths:
        names = pq.read_schema(p).names
        missing = [c for c in wanted if c not in names]
        if missing:
            raise LayoutError(f"{p}: missing episode metadata columns {missing}; columns found: {names}")
        rows.extend(pq.read_table(p, columns=wanted).to_pylist())
    # Rows of one data file are the episodes stored in it, in order: the file's first row is the
    # smallest dataset_from_index among them.
    file_start: dict[tuple[int, int], int] = {}
    for r in rows:
        loc = (r["data/chunk_index"], r["data/file_index"])
        file_start[loc] = min(file_start.get(loc, r["dataset_from_index"]), r["dataset_from_index"])
    out = []
    for r in sorted(rows, key=lambda r: r["episode_index"]):
        loc = (r["data/chunk_index"], r["data/file_index"])
        data_file = root / info["data_path"].format(chunk_index=loc[0], file_index=loc[1])
        videos = tuple(
            (key, root / info["video_path"].format(video_key=key, chunk_index=r[f"videos/{key}/chunk_index"],
                                                   file_index=r[f"videos/{key}/file_index"]),
             float(r[f"videos/{key}/from_timestamp"]))
            for key in video_keys
        )
        out.append(LeRobotEpisode(int(r["episode_index"]), tuple(r["tasks"] or ()), int(r["length"]), data_file,
                                  int(r["dataset_from_index"]) - file_start[loc], videos))
    return out


def _episodes_v21(root: Path, info: dict[str, Any], video_keys: list[str]) -> list[LeRobotEpisode]:
    path = root / EPISODES_V21
    if not path.exists():
        raise LayoutError(f"{path}: missing (LeRobot v2.1 lists its episodes there)")
    chunks = int(info.get("chunks_size", 1000))
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            r = json.loads(line)
            idx, length = int(r["episode_index"]), int(r["length"])
            tasks = r.get("tasks") or []
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            raise LayoutError(f"{path}: line {n} is not an episode record ({exc})") from None
        chunk = idx // chunks
        data_file = root / info["data_path"].format(episode_chunk=chunk, episode_index=idx)
        videos = tuple((key, root / info["video_path"].format(episode_chunk=chunk, video_key=key, episode_index=idx), 0.0)
                       for key in video_keys)
        out.append(LeRobotEpisode(idx, tuple(tasks), length, data_file, 0, videos))
    return sorted(out, key=lambda e: e.index)


def episode_key(index: int) -> str:
    return f"episode_{index:06d}"


@lru_cache(maxsize=8)
def _by_index(eps: tuple[LeRobotEpisode, ...]) -> dict[int, LeRobotEpisode]:
    return {ep.index: ep for ep in eps}


def episode_by_key(layout: InputLayout, key: str) -> LeRobotEpisode:
    index = int(key.rsplit("_", 1)[1])
    found = _by_index(episodes(layout)).get(index)
    if found is None:
        raise EpisodeError(layout.root, f"episode {index} is no longer in the episode metadata")
    return found


def signature(ep: LeRobotEpisode) -> str:
    """Change detector for resume: the episode's metadata and the stats of its files."""
    h = hashlib.sha1(repr((ep.index, ep.tasks, ep.length, ep.row_offset)).encode())
    for path in (ep.data_file, *(v[1] for v in ep.videos)):
        try:
            st = path.stat()
            h.update(f"{path.name}:{st.st_size}:{st.st_mtime_ns};".encode())
        except FileNotFoundError:
            h.update(f"{path.name}:-;".encode())
    return h.hexdigest()[:16]


def read_episode_table(layout: InputLayout, ep: LeRobotEpisode) -> pa.Table:
    """The episode's rows as stored, checked against its metadata (count and episode_index)."""
    if not ep.data_file.exists():
        raise EpisodeError(ep.data_file, "missing data file")
    try:
        pf = pq.ParquetFile(ep.data_file)
        if layout.kind == LEROBOT_V21:
            table = pf.read()
        else:
            table = _read_rows(pf, ep.data_file, ep.row_offset, ep.length)
    except EpisodeError:
        raise
    except Exception as exc:
        raise EpisodeError(ep.data_file, f"unreadable Parquet ({type(exc).__name__}: {exc})") from None
    if len(table) != ep.length:
        raise EpisodeError(ep.data_file, f"episode {ep.index} has {len(table)} rows, its metadata says {ep.length}")
    if "episode_index" in table.column_names:
        idx = table.column("episode_index").to_numpy()
        if not (idx == ep.index).all():
            raise EpisodeError(ep.data_file, f"rows {ep.row_offset}..{ep.row_offset + ep.length - 1} are not all episode {ep.index} "
                                             "(meta/episodes and the data disagree)")
    return table


def _read_rows(pf: pq.ParquetFile, path: Path, offset: int, length: int) -> pa.Table:
    """Rows [offset, offset + length) of a Parquet file, reading only the row groups they span.

    lerobot does not align row groups with episodes; when the groups an episode spans hold many
    more rows than it has (a file written as one big row group), the whole file is read once and
    kept for the next episodes of the same file, instead of being read again for each.
    """
    groups, start = [], 0
    first_start = None
    for g in range(pf.metadata.num_row_groups):
        n = pf.metadata.row_group(g).num_rows
        if start + n > offset and start < offset + length:
            groups.append(g)
            first_start = start if first_start is None else first_start
        start += n
    if not groups:
        return pf.schema_arrow.empty_table()
    spanned = sum(pf.metadata.row_group(g).num_rows for g in groups)
    if spanned > 4 * length:
        st = path.stat()
        return _whole_file(str(path), st.st_mtime_ns, st.st_size).slice(offset, length)
    return pf.read_row_groups(groups).slice(offset - first_start, length)


@lru_cache(maxsize=1)
def _whole_file(path: str, mtime_ns: int, size: int) -> pa.Table:
    return pq.read_table(path, memory_map=True)


def episode_video_times(ep: LeRobotEpisode, key: str, timestamps: np.ndarray) -> tuple[Path, np.ndarray]:
    """The mp4 and the in-file times of the given episode timestamps for one video key."""
    for k, path, from_ts in ep.videos:
        if k == key:
            return path, from_ts + np.asarray(timestamps, dtype=np.float64)
    raise KeyError(key)


def fingerprint(table: pa.Table) -> str:
    """Content hash of the episode's rows as read (recorded in the manifest)."""
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as writer:
        writer.write_table(table)
    return hashlib.blake2b(sink.getvalue().to_pybytes(), digest_size=16).hexdigest()
