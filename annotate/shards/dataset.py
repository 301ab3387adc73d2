"""The on-disk dataset: staging of annotated episodes, LeRobot v3.0 shards and meta files.

Layout of an output folder:

    data/chunk-000/file-000.parquet    frame rows, zstd, many episodes per file, one row group each
    meta/info.json                     LeRobot features (dtype / shape / names), fps, totals, paths
    meta/stats.json                    per-feature min / max / mean / std / count / q01..q99
    meta/tasks.parquet                 task_index with the task string as the index (LeRobot)
    meta/episodes/chunk-000/file-000.parquet   per-episode rows (length, data file, stats, ...)
    meta/manifest.json                 the run: tool + schema version, options, counts, source
                                       fingerprints, rejects with reasons, the SHA-256 and size
                                       of every other data and meta file; written last, so it
                                       marks a complete dataset
    .staging/                          only while a run is in progress (see below)

Why staging: workers finish episodes in any order and a run may be killed at any moment, yet the
shards must come out identical for any worker count and after any resume. So each worker writes
its episode to `.staging/` as one Arrow IPC file plus a JSON sidecar, both by atomic rename (the
sidecar last: it is the commit). Only when every episode is staged does the writer assemble the
shards in the selection's order, assigning episode_index / index / task_index; it builds them in
`.building/`, moves them into place, writes the manifest, then drops the staging folder. This
module is the only code that touches the output folder.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from annotate import __version__
from annotate.shards.schema import IMAGE_TYPE, feature_shape, frame_schema, hf_feature, is_numeric, leaf_type, lerobot_feature
from annotate.shards.store import LocalStore, Store, open_store
from annotate.shards.stats import ImageStats, RunningStats, episode_stats, image_episode_stats, staged_image_stats

STAGING = ".staging"
MANIFEST = "meta/manifest.json"
BUILDING = ".building"
CHUNKS_SIZE = 1000
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
INDEX_COLUMNS = ("episode_index", "index", "task_index")
# A data file also closes after this many episodes (row groups): a Parquet writer keeps every row
# group's metadata in memory until the file closes, so this bounds the writer's memory when
# episodes are small (labels only) and the size limit alone would put thousands in one file.
MAX_EPISODES_PER_FILE = 500


def sha256_file(path: Path) -> str:
    """Streaming SHA-256 of a file (a data file is up to --file-mb; never read whole)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def dataset_files(out: Path) -> list[Path]:
    """Every file of a finished dataset but the manifest: what the manifest vouches for."""
    found = [p for name in ("data", "meta") for p in (out / name).rglob("*") if p.is_symlink() or not p.is_dir()]
    return sorted(p for p in found if p != out / MANIFEST)


def file_digests(out: Path) -> dict[str, dict[str, Any]]:
    """{relative path: {sha256, bytes}} of every data and meta file, so `annotate validate` can tell
    a file changed after the run wrote it. The bytes are the same for any worker count, so are these."""
    return {p.relative_to(out).as_posix(): {"sha256": sha256_file(p), "bytes": p.stat().st_size}
            for p in dataset_files(out)}


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write via a temporary file in the same folder and rename: readers see all or nothing."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except BaseException:  # a full disk or Ctrl-C: leave no half-written file behind
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, _json_bytes(obj))


def _json_bytes(obj: Any) -> bytes:
    return (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode()


# --------------------------------------------------------------------------- columns -> Arrow


def to_arrow(values: Any, field: pa.Field) -> pa.Array:
    """Convert one column of an AnnotatedEpisode to the field's Arrow type.

    Fixed-size lists take a (T, N) or (T, N, M) array; images a list of JPEG bytes; strings a
    sequence of str (None is refused: LeRobot's collate cannot batch it, so a source writes the
    column's neutral value instead); Arrow arrays (a source's pass-through columns) are taken as
    they are, cast to the field's type.
    """
    t = field.type
    if isinstance(values, (pa.Array, pa.ChunkedArray)):  # a source's pass-through column, as read
        arr = values.combine_chunks() if isinstance(values, pa.ChunkedArray) else values
        return arr if arr.type.equals(t) else arr.cast(t)
    if t == IMAGE_TYPE:
        data = pa.array(values, type=pa.binary())
        return pa.StructArray.from_arrays([data, pa.nulls(len(data), pa.string())], fields=list(t))
    if pa.types.is_fixed_size_list(t):
        shape, leaf = feature_shape(t), leaf_type(t)
        arr = np.ascontiguousarray(values, dtype=leaf.to_pandas_dtype())
        if arr.ndim != 1 + len(shape) or arr.shape[1:] != shape:
            raise ValueError(f"column {field.name}: expected shape (T, {', '.join(map(str, shape))}), got {arr.shape}")
        out: pa.Array = pa.array(arr.reshape(-1), type=leaf)
        for size in reversed(shape):
            out = pa.FixedSizeListArray.from_arrays(out, size)
        return out
    if pa.types.is_string(t):
        arr = pa.array(values, type=t, from_pandas=False)
        if arr.null_count:
            raise ValueError(f"column {field.name}: {arr.null_count} null value(s); write '' where it does not apply")
        return arr
    return pa.array(np.asarray(values), type=t)


def episode_table(columns: dict[str, Any], schema: pa.Schema) -> pa.Table:
    """The staged table of one episode: every schema column but the index columns."""
    fields = [f for f in schema if f.name not in INDEX_COLUMNS]
    missing = [f.name for f in fields if f.name not in columns]
    extra = sorted(set(columns) - {f.name for f in fields})
    if missing or extra:
        raise ValueError(f"episode columns do not match the schema: missing {missing}, unexpected {extra}")
    arrays = [to_arrow(columns[f.name], f) for f in fields]
    lengths = {len(a) for a in arrays}
    if len(lengths) != 1:
        raise ValueError(f"episode columns have different lengths: {sorted(lengths)}")
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields))


# --------------------------------------------------------------------------- staging


def episode_slug(key: str) -> str:
    """A file name for an episode key: readable, and unique thanks to a short hash."""
    readable = re.sub(r"[^A-Za-z0-9._-]+", "_", key).strip("_")[-80:]
    return f"{readable}-{hashlib.sha1(key.encode()).hexdigest()[:10]}"


class Staging:
    """Per-episode results of a run in progress, under <out>/.staging/ on the run's store (a local
    folder or an object store every worker sees)."""

    def __init__(self, out: Path | str | Store) -> None:
        self.store = open_store(out)
        self.dir = f"{STAGING}/episodes"
        self.run_key = f"{STAGING}/run.json"

    def exists(self) -> bool:
        return self.store.exists(self.run_key)

    def begin(self, run: dict[str, Any]) -> None:
        if self.store.local_root is not None:
            (self.store.local_root / self.dir).mkdir(parents=True, exist_ok=True)
        self.store.write_bytes(self.run_key, _json_bytes(run))

    def run(self) -> dict[str, Any]:
        return json.loads(self.store.read_bytes(self.run_key))

    def _key(self, key: str, ext: str) -> str:
        return f"{self.dir}/{episode_slug(key)}.{ext}"

    def sidecar(self, key: str) -> dict[str, Any] | None:
        try:
            return json.loads(self.store.read_bytes(self._key(key, "json")))
        except (FileNotFoundError, json.JSONDecodeError):
            return None

    def sidecars(self, keys: list[str]) -> dict[str, dict[str, Any]]:
        """The staged sidecars of `keys` that exist: ONE listing of the staging prefix, then reads
        of only those present (threaded on an object store, where each read is a round trip)."""
        listed = self.store.list(self.dir)
        present = [k for k in keys if self._key(k, "json") in listed]
        if self.store.local_root is not None or len(present) < 2:
            found = [self.sidecar(k) for k in present]
        else:
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(max_workers=SCAN_THREADS) as pool:
                found = list(pool.map(self.sidecar, present))
        return {k: sc for k, sc in zip(present, found) if sc is not None}

    def write_ok(self, key: str, table: pa.Table, sidecar: dict[str, Any]) -> None:
        sink = pa.BufferOutputStream()  # one episode, bounded by the worker's limits; one whole write
        with pa.ipc.new_file(sink, table.schema) as writer:
            writer.write_table(table)
        self.store.write_bytes(self._key(key, "arrow"), sink.getvalue().to_pybytes())
        self.store.write_bytes(self._key(key, "json"), _json_bytes({**sidecar, "status": "ok"}))  # the commit

    def write_reject(self, key: str, sidecar: dict[str, Any]) -> None:
        self.store.delete(self._key(key, "arrow"))
        self.store.write_bytes(self._key(key, "json"), _json_bytes({**sidecar, "status": "rejected"}))

    def table(self, key: str) -> pa.Table:
        with self.store.open_input(self._key(key, "arrow")) as source:
            return pa.ipc.open_file(source).read_all()

    def staged(self, keys: list[str]) -> int:
        """How many of `keys` have a staged result (done, or rejected)."""
        listed = self.store.list(self.dir)
        return sum(self._key(k, "json") in listed for k in keys)

    def remove(self) -> None:
        self.store.delete_tree(STAGING)


SCAN_THREADS = 16  # sidecar reads in flight while resuming from an object store


# --------------------------------------------------------------------------- assembly


@dataclass
class DatasetSpec:
    """What the writer needs to know about the dataset beyond its episodes."""

    source: str
    fps: float
    robot_type: str
    schema: pa.Schema
    feature_names: dict[str, list[str]]  # names of vector entries, e.g. observation.state
    image_size: int | None
    file_mb: float = 100.0
    image_shapes: dict[str, tuple[int, int, int]] = field(default_factory=dict)  # per column, overrides image_size


class _ShardWriter:
    """Writes row groups into data/chunk-NNN/file-NNN.parquet, rolling over at `file_mb`."""

    def __init__(self, root: Path, schema: pa.Schema, file_mb: float,
                 on_close: Callable[[Path], None] | None = None) -> None:
        self.root, self.file_mb, self.on_close = root, file_mb, on_close
        self.path: Path | None = None
        hf = {"info": {"features": {f.name: hf_feature(f.type) for f in schema}}}
        self.schema = schema.with_metadata({**(schema.metadata or {}), b"huggingface": json.dumps(hf).encode()})
        self.compression = {f.name: ("none" if f.type == IMAGE_TYPE else "zstd") for f in schema}
        self.file_counter = -1
        self.row_groups = 0
        self.writer: pq.ParquetWriter | None = None
        self.sink: pa.OSFile | None = None

    @property
    def location(self) -> tuple[int, int]:
        return divmod(self.file_counter, CHUNKS_SIZE)

    def _open(self) -> None:
        self.close()
        self.file_counter += 1
        self.row_groups = 0
        chunk, file = self.location
        path = self.root / DATA_PATH.format(chunk_index=chunk, file_index=file)
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.sink = pa.OSFile(str(path), "wb")
        self.writer = pq.ParquetWriter(
            self.sink, self.schema, compression=self.compression, use_dictionary=True,
            write_statistics=True, store_schema=True,
        )

    def write(self, table: pa.Table) -> tuple[int, int]:
        if (self.writer is None or self.sink.tell() >= self.file_mb * 1024 * 1024
                or self.row_groups >= MAX_EPISODES_PER_FILE):
            self._open()
        self.row_groups += 1
        self.writer.write_table(table.cast(self.schema), row_group_size=max(len(table), 1))
        return self.location

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.sink.close()
            self.writer = self.sink = None
            if self.on_close is not None:
                self.on_close(self.path)


def assemble(
    out: Path | str | Store,
    staging: Staging,
    ordered_keys: list[str],
    spec: DatasetSpec,
    manifest: dict[str, Any],
    episode_fields: list[str],
) -> dict[str, Any]:
    """Build the final dataset from fully staged episodes, in `ordered_keys` order.

    Returns the totals it wrote. Rejected episodes are skipped; their sidecars feed the manifest.
    A local folder builds in <out>/.building and swaps it in; any other store builds in a local
    temporary folder and uploads each data file as soon as it is closed (so local disk holds about
    one data file, never the dataset), then the meta files, then the manifest.
    """
    store = open_store(out)
    if not isinstance(store, LocalStore):
        with tempfile.TemporaryDirectory(prefix="hyt-assemble-") as tmp:
            return _assemble(Path(tmp), _Upload(store, Path(tmp)), staging, ordered_keys, spec, manifest, episode_fields)
    out = store.local_root
    build = out / BUILDING
    shutil.rmtree(build, ignore_errors=True)
    build.mkdir(parents=True)
    return _assemble(build, None, staging, ordered_keys, spec, manifest, episode_fields, out)


class _Upload:
    """Publishes a remote build file by file: the old dataset's manifest goes first (so no reader
    takes a half-replaced dataset for complete), each finished file is uploaded whole and its
    local copy dropped, the manifest last."""

    def __init__(self, store: Store, build: Path) -> None:
        self.store, self.build = store, build
        self.files: dict[str, dict[str, Any]] = {}
        store.delete(MANIFEST)
        for name in ("data", "meta"):
            store.delete_tree(name)

    def __call__(self, path: Path) -> None:
        rel = path.relative_to(self.build).as_posix()
        self.files[rel] = {"sha256": sha256_file(path), "bytes": path.stat().st_size}
        self.store.put_file(path, rel)
        path.unlink(missing_ok=True)

    def finish(self, manifest: dict[str, Any]) -> None:
        for path in dataset_files(self.build):
            self(path)
        files = dict(sorted(self.files.items(), key=lambda kv: Path(kv[0])))  # file_digests' order
        self.store.write_bytes(MANIFEST, _json_bytes({**manifest, "files": files, "complete": True}))


def _assemble(build: Path, upload: _Upload | None, staging: Staging, ordered_keys: list[str], spec: DatasetSpec,
              manifest: dict[str, Any], episode_fields: list[str], out: Path | None = None) -> dict[str, Any]:
    """The writer's body; `upload` None: build in `out`/.building and swap it in."""
    ok_keys = [k for k in ordered_keys if (staging.sidecar(k) or {}).get("status") == "ok"]

    numeric = [f for f in spec.schema if is_numeric(f.type)]
    cameras = [f.name for f in spec.schema if f.type == IMAGE_TYPE]
    running = _value_ranges(staging, ok_keys, numeric)
    images = {name: ImageStats() for name in cameras}

    shards = _ShardWriter(build, spec.schema, spec.file_mb, on_close=upload)
    tasks: dict[str, int] = {}
    episodes: list[dict[str, Any]] = []
    offset = 0
    for episode_index, key in enumerate(ok_keys):
        sidecar = staging.sidecar(key)
        table = staging.table(key)
        n = len(table)
        task_index = tasks.setdefault(sidecar["task"], len(tasks))
        index = np.arange(offset, offset + n, dtype=np.int64)
        table = (
            table.append_column("episode_index", pa.array(np.full(n, episode_index, dtype=np.int64)))
            .append_column("index", pa.array(index))
            .append_column("task_index", pa.array(np.full(n, task_index, dtype=np.int64)))
            .select(spec.schema.names)
        )
        chunk, file = shards.write(table)
        row: dict[str, Any] = {
            "episode_index": episode_index,
            "tasks": [sidecar["task"]],
            "length": n,
            "data/chunk_index": chunk,
            "data/file_index": file,
            "dataset_from_index": offset,
            "dataset_to_index": offset + n,
            "meta/episodes/chunk_index": 0,
            "meta/episodes/file_index": 0,
        }
        for f in numeric:
            values = column_values(table.column(f.name))
            running[f.name].add(values.reshape(n, -1))
            for stat, v in episode_stats(values, feature_shape(f.type)).items():
                row[f"stats/{f.name}/{stat}"] = v
        for name in cameras:
            ep_images = staged_image_stats(sidecar, name) or image_episode_stats(
                table.column(name).combine_chunks().field("bytes").to_pylist())
            images[name].merge(ep_images)
            for stat, v in ep_images.to_json().items():
                row[f"stats/{name}/{stat}"] = v
        for name in episode_fields:
            row[f"hyt/{name}"] = sidecar["episode"][name]
        episodes.append(row)
        offset += n
    shards.close()

    meta = build / "meta"
    meta.mkdir(parents=True, exist_ok=True)
    _write_tasks(meta / "tasks.parquet", tasks)
    _write_episodes(build / EPISODES_PATH.format(chunk_index=0, file_index=0), episodes, episode_fields)
    stats: dict[str, Any] = {}
    if ok_keys:
        stats = {f.name: running[f.name].to_json(feature_shape(f.type)) for f in numeric}
        stats.update({name: images[name].to_json() for name in cameras})
    atomic_write_json(meta / "stats.json", stats)
    info = _info_json(spec, len(episodes), offset, len(tasks), shards.file_counter + 1)
    atomic_write_json(meta / "info.json", info)
    totals = {"episodes": len(episodes), "frames": offset, "tasks": len(tasks), "data_files": shards.file_counter + 1}
    if upload is not None:
        upload.finish({**manifest, "totals": totals})
        return totals

    # Swap the built folders in; the manifest, written last, marks the dataset complete.
    for name in ("data", "meta"):
        shutil.rmtree(out / name, ignore_errors=True)
    (out / "data").mkdir(exist_ok=True)
    for child in (build / "data").iterdir() if (build / "data").exists() else ():
        os.replace(child, out / "data" / child.name)
    os.replace(build / "meta", out / "meta")
    shutil.rmtree(build, ignore_errors=True)
    atomic_write_json(out / MANIFEST, {**manifest, "totals": totals, "files": file_digests(out), "complete": True})
    return totals


def column_values(col: pa.ChunkedArray | pa.Array) -> np.ndarray:
    """A numeric or boolean column (scalars or fixed-size lists) as a (T, *shape) float64 array."""
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    shape = feature_shape(arr.type)
    flat = arr
    for _ in shape:
        flat = flat.flatten()
    if pa.types.is_boolean(leaf_type(arr.type)):
        flat = flat.cast(pa.int8())
    return flat.to_numpy(zero_copy_only=False).astype(np.float64).reshape((len(arr), *shape))


def _value_ranges(staging: Staging, ok_keys: list[str], numeric: list[pa.Field]) -> dict[str, RunningStats]:
    """Pass 1: the range of every numeric feature over the staged episodes, which bounds the
    quantile histograms of pass 2. The index columns are not staged: their ranges follow from
    the sidecars (lengths, tasks)."""
    lo: dict[str, np.ndarray] = {}
    hi: dict[str, np.ndarray] = {}
    staged = [f for f in numeric if f.name not in INDEX_COLUMNS]
    frames, tasks = 0, set()
    for k in ok_keys:
        sidecar = staging.sidecar(k)
        frames += sidecar["length"]
        tasks.add(sidecar["task"])
        table = staging.table(k).select([f.name for f in staged])
        for f in staged:
            v = column_values(table.column(f.name)).reshape(len(table), -1)
            lo[f.name] = v.min(axis=0) if f.name not in lo else np.minimum(lo[f.name], v.min(axis=0))
            hi[f.name] = v.max(axis=0) if f.name not in hi else np.maximum(hi[f.name], v.max(axis=0))
    top = {"episode_index": len(ok_keys) - 1, "index": frames - 1, "task_index": len(tasks) - 1}
    for name, value in top.items():
        lo[name], hi[name] = np.zeros(1), np.full(1, float(max(value, 0)))
    out = {}
    for f in numeric:
        dims = int(np.prod(feature_shape(f.type) or (1,)))
        out[f.name] = RunningStats(lo.get(f.name, np.zeros(dims)), hi.get(f.name, np.zeros(dims)))
    return out


def _write_tasks(path: Path, tasks: dict[str, int]) -> None:
    # LeRobot v3 keeps tasks as a pandas frame indexed by the task string.
    import pandas as pd

    df = pd.DataFrame({"task_index": np.array(list(tasks.values()), dtype=np.int64)},
                      index=pd.Index(list(tasks.keys()), name="task"))
    df.to_parquet(path)


def _write_episodes(path: Path, rows: list[dict[str, Any]], episode_fields: list[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not rows:
        pq.write_table(pa.table({"episode_index": pa.array([], pa.int64())}), path)
        return
    table = pa.Table.from_pylist(rows)
    pq.write_table(table, path, compression="zstd")


def _int_if_integral(x: float) -> int | float:
    """LeRobot writes fps and file sizes as ints (30, 100); keep a fractional rate as it is."""
    return int(x) if float(x).is_integer() else float(x)


def _info_json(spec: DatasetSpec, episodes: int, frames: int, tasks: int, data_files: int) -> dict[str, Any]:
    features: dict[str, Any] = {}
    for f in spec.schema:
        shape = spec.image_shapes.get(f.name) or ((spec.image_size, spec.image_size, 3) if f.type == IMAGE_TYPE else None)
        features[f.name] = lerobot_feature(f, spec.feature_names.get(f.name), shape)
    return {
        "codebase_version": "v3.0",
        "robot_type": spec.robot_type,
        "total_episodes": episodes,
        "total_frames": frames,
        "total_tasks": tasks,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": _int_if_integral(spec.file_mb),
        "video_files_size_in_mb": 500,
        "fps": _int_if_integral(spec.fps),
        "splits": {"train": f"0:{episodes}"},
        "data_path": DATA_PATH,
        "video_path": None,
        "features": features,
        "hyt_annotate": {
            "tool_version": __version__,
            "schema_version": frame_schema().version,
            "source": spec.source,
            "data_files": data_files,
        },
    }


# --------------------------------------------------------------------------- reading back


def data_files(root: Path) -> list[Path]:
    return sorted((root / "data").glob("chunk-*/file-*.parquet"))


def iter_episode_tables(root: Path, columns: list[str] | None = None) -> Iterator[pa.Table]:
    """Each episode of a dataset as its own table (one row group = one episode), in order."""
    for path in data_files(root):
        pf = pq.ParquetFile(path)
        for rg in range(pf.num_row_groups):
            yield pf.read_row_group(rg, columns=columns)


def read_manifest(root: Path | str | Store) -> dict[str, Any] | None:
    try:
        return json.loads(open_store(root).read_bytes(MANIFEST))
    except FileNotFoundError:
        return None
