"""Read access to an annotated dataset for training: where each episode is, and its columns.

A dataset folder (annotate.shards.dataset) holds data/chunk-NNN/file-NNN.parquet with one row group per
episode. Training streams episode by episode, so the unit here is an `EpisodeLocation` (file, row
group) found from the Parquet footers alone; nothing but metadata is read when a dataset opens.
Opening also checks, once and with errors that say what to do, everything the HyT samples need:
the columns, their types, and that the dataset has thoughts at all.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from annotate.shards.dataset_open import UnreadableDataset, open_for_reading
from annotate.shards.schema import IMAGE_TYPE

IMAGE_COLUMN = "observation.images.base"
TEXT_COLUMNS = ("task_prompt", "thought")
OPTIONAL_TEXT = "gripper_text"  # ClevrSkills only; other sources have no gripper sentence
INDEX_COLUMNS = ("episode_index", "frame_index", "index")


class DatasetError(ValueError):
    """The dataset cannot feed HyT training as it is; the message says why and what to do."""


@dataclass(frozen=True)
class EpisodeLocation:
    """One episode in the shards: its row group, its rows' global indices, its thought count."""

    file: Path
    row_group: int
    episode_index: int
    start: int  # global `index` of its first frame
    num_frames: int
    num_thoughts: int


@dataclass
class EpisodeFrames:
    """The columns of one episode that HyT samples use, as plain Python / numpy values."""

    index: np.ndarray  # (T,) int64 global frame index
    episode_index: np.ndarray
    frame_index: np.ndarray
    action: np.ndarray  # (T, D) float32
    task_prompt: list[str]
    thought: list[str | None]
    gripper_text: list[str] | None
    jpeg: list[bytes] | None

    @property
    def has_thought(self) -> np.ndarray:
        return np.array([bool(t and t.strip()) for t in self.thought], dtype=bool)


class ShardReader:
    """Opens a dataset folder, checks it for HyT use, and reads episodes from its shards."""

    def __init__(self, root: str | Path, images: bool = True) -> None:
        self.root = Path(root)
        try:
            layout = open_for_reading(self.root, reader="HyT training")
        except UnreadableDataset as exc:
            raise DatasetError(str(exc)) from None
        self.info: dict[str, Any] = layout.info
        self.files = layout.files
        if not self.files:
            raise DatasetError(f"{self.root / 'data'} holds no chunk-*/file-*.parquet shards; the dataset is empty or incomplete")
        self.schema = pq.read_schema(self.files[0])
        self._check_schema(self.files[0], self.schema, images)
        self.images = images
        self.has_gripper_text = OPTIONAL_TEXT in self.schema.names
        self.action_dim = self.schema.field("action").type.list_size
        self.episodes = self._locate()
        if not self.episodes:
            raise DatasetError(f"the shards under {self.root / 'data'} hold no episodes")

    def _check_schema(self, path: Path, schema: pa.Schema, images: bool) -> None:
        names = set(schema.names)
        missing = [c for c in (*TEXT_COLUMNS, "action", *INDEX_COLUMNS) if c not in names]
        if "thought" in missing:
            raise DatasetError(
                f"{path} has no 'thought' column: this dataset carries no thoughts, so HyT has nothing to "
                "think or follow. Annotate it with thoughts (annotate clevrskills / libero ...), or train "
                "act-only with weights={'act': 1.0}"
            )
        if missing:
            raise DatasetError(f"{path} lacks column(s) {missing} that HyT samples need; re-annotate the dataset with annotate")
        action = schema.field("action").type
        if not pa.types.is_fixed_size_list(action) or not pa.types.is_floating(action.value_type):
            raise DatasetError(f"{path}: column 'action' is {action}, expected a fixed-size list of floats")
        if images:
            if IMAGE_COLUMN not in names:
                raise DatasetError(
                    f"{path} has no '{IMAGE_COLUMN}' column (annotated with --images none?); pass images=False "
                    "for text-only samples, or re-annotate with --images jpeg"
                )
            if schema.field(IMAGE_COLUMN).type != IMAGE_TYPE:
                raise DatasetError(f"{path}: column '{IMAGE_COLUMN}' is {schema.field(IMAGE_COLUMN).type}, expected struct<bytes, path> (JPEG)")

    def _locate(self) -> list[EpisodeLocation]:
        out: list[EpisodeLocation] = []
        for path in self.files:
            pf = pq.ParquetFile(path)
            if pf.schema_arrow.names != self.schema.names:
                raise DatasetError(f"{path} has columns {pf.schema_arrow.names}, {self.files[0]} has {self.schema.names}; the shards come from different runs")
            meta = pf.metadata
            # Parquet leaf columns, not Arrow fields: the image struct alone is two leaves.
            cols = {meta.schema.column(i).path: i for i in range(meta.num_columns)}
            for rg in range(meta.num_row_groups):
                group = meta.row_group(rg)
                n = group.num_rows
                ep_stats = group.column(cols["episode_index"]).statistics
                ix_stats = group.column(cols["index"]).statistics
                th_stats = group.column(cols["thought"]).statistics
                if ep_stats is not None and ep_stats.has_min_max and ix_stats is not None and ix_stats.has_min_max:
                    episode, start = int(ep_stats.min), int(ix_stats.min)
                    if int(ep_stats.max) != episode:
                        raise DatasetError(f"{path} row group {rg} holds several episodes; annotate writes one per row group")
                else:  # no footer statistics: read the two small columns
                    t = pf.read_row_group(rg, columns=["episode_index", "index"])
                    episode, start = int(t.column(0)[0].as_py()), int(t.column(1)[0].as_py())
                # A frame without a thought holds '' (schema 2.0; null in older datasets): the footer
                # answers when the group has neither, else the column is read and counted.
                footer_ok = (th_stats is not None and th_stats.has_null_count and th_stats.null_count == 0
                             and th_stats.has_min_max and th_stats.min not in ("", b""))
                if footer_ok:
                    with_thought = n
                else:
                    thought = pf.read_row_group(rg, columns=["thought"]).column(0).to_pylist()
                    with_thought = sum(1 for x in thought if x)
                out.append(EpisodeLocation(path, rg, episode, start, n, with_thought))
        return out

    @property
    def num_frames(self) -> int:
        return sum(e.num_frames for e in self.episodes)

    @property
    def num_thoughts(self) -> int:
        """Frames with a thought (neither '' nor null)."""
        return sum(e.num_thoughts for e in self.episodes)

    def columns(self) -> list[str]:
        cols = [*INDEX_COLUMNS, "action", *TEXT_COLUMNS]
        if self.has_gripper_text:
            cols.append(OPTIONAL_TEXT)
        if self.images:
            cols.append(IMAGE_COLUMN)
        return cols

    def read(self, loc: EpisodeLocation) -> EpisodeFrames:
        """Read one episode's row group. JPEG bytes stay encoded: decoding is the consumer's, lazily."""
        try:
            t = pq.ParquetFile(loc.file).read_row_group(loc.row_group, columns=self.columns())
        except Exception as exc:  # a damaged page: pyarrow raises OSError, ArrowInvalid, ... by codec
            raise DatasetError(
                f"{loc.file} row group {loc.row_group} (episode {loc.episode_index}): unreadable ({exc}); the file "
                f"is damaged. Run `annotate validate {self.root}` for every problem, and re-annotate with --overwrite"
            ) from None
        n = t.num_rows
        if n != loc.num_frames:
            raise DatasetError(f"{loc.file} row group {loc.row_group}: {n} rows, its footer says {loc.num_frames}; the file is damaged")
        action = t.column("action").combine_chunks()
        values = action.flatten().to_numpy(zero_copy_only=False).astype(np.float32, copy=False).reshape(n, -1)
        if action.null_count:
            raise DatasetError(f"{loc.file} row group {loc.row_group} (episode {loc.episode_index}): column 'action' has {action.null_count} null rows")
        task = t.column("task_prompt").to_pylist()
        if any(p is None for p in task):
            raise DatasetError(f"{loc.file} episode {loc.episode_index}: column 'task_prompt' has nulls; every frame needs its task prompt")
        jpeg = None
        if self.images:
            jpeg = t.column(IMAGE_COLUMN).combine_chunks().field("bytes").to_pylist()
            if any(b is None for b in jpeg):
                raise DatasetError(f"{loc.file} episode {loc.episode_index}: column '{IMAGE_COLUMN}' has frames without JPEG bytes")
        return EpisodeFrames(
            index=t.column("index").to_numpy(),
            episode_index=t.column("episode_index").to_numpy(),
            frame_index=t.column("frame_index").to_numpy(),
            action=values,
            task_prompt=task,
            thought=t.column("thought").to_pylist(),
            gripper_text=t.column(OPTIONAL_TEXT).to_pylist() if self.has_gripper_text else None,
            jpeg=jpeg,
        )

    def locate_index(self, index: int) -> tuple[EpisodeLocation, int]:
        """The episode holding global frame `index`, and the row within it."""
        for loc in self.episodes:
            if loc.start <= index < loc.start + loc.num_frames:
                return loc, index - loc.start
        raise IndexError(f"frame index {index} is outside the dataset (0..{self.num_frames - 1})")
