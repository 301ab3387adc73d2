"""Where the objects are, for the viewer and the report: ClevrSkills' projected mesh boxes of
the base camera (`extra/actor_mesh_bbox/base_camera/<name>_<id>.npy`) and the actors' world
positions (`extra/actors.npy`), in the dataset-wide object columns of annotate.labels.objects.

Both are read defensively (exact shapes, finite values, a bounded number of objects, regular
files inside the demo folder); a demo without them gets false masks, since they are a help for
inspecting labels, not labels. Actors in actors.npy are in creation order, which is the order
of their ids (`yellow cube_13` before `green hexagon_14`).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from annotate import safe_io
from annotate.episode import EpisodeError, EpisodeRef
from annotate.labels.objects import bounded_object_list
from annotate.sources.base import Scan, in_process
from annotate.labels.objects import object_columns as shared_columns
from annotate.formats import clevrskills as native

BOX_DIR = "extra/actor_mesh_bbox/base_camera"
ACTORS = "extra/actors.npy"
MAX_OBJECTS = 32
_ACTOR_WIDTH = 13  # pos(3) quat(4) vel(3) angvel(3)
_NAME_ID = re.compile(r"^(.+)_(\d+)$")


def _object_names(folder: Path, info: dict[str, Any]) -> list[str]:
    """"<name>_<id>" of every object, in id order."""
    names = set()
    textures = info.get("textures")
    if isinstance(textures, dict):
        names |= {str(k) for k in textures}
    for prompt in info.get("prompts") or []:
        if isinstance(prompt, str):
            names |= set(re.findall(r"\{(?:obj|tex):([^}]+)\}", prompt))
    box_dir = folder / BOX_DIR
    if box_dir.is_dir() and not box_dir.is_symlink():
        names |= {p.stem for p in box_dir.glob("*.npy") if p.is_file() and not p.is_symlink()}
    good = [n for n in names if _NAME_ID.match(n)]
    return sorted(good, key=lambda n: int(_NAME_ID.match(n).group(2)))[:MAX_OBJECTS]  # type: ignore[union-attr]


def display_name(name_id: str) -> str:
    m = _NAME_ID.match(name_id)
    return m.group(1) if m else name_id


def _load(path: Path) -> np.ndarray | None:
    if not path.is_file() or path.is_symlink() or path.stat().st_size > 64 << 20:
        return None
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError):
        return None
    return arr if np.issubdtype(arr.dtype, np.number) and np.isfinite(arr).all() else None


def slot_names(folder: Path, info: dict[str, Any]) -> tuple[list[str], list[str]]:
    """("<name>_<id>" of every object in id order, the name each has in the dataset's object
    list). Ids differ between demos, so the list names objects by what they are ("yellow
    cube"); a second object of the same kind in one demo is "yellow cube 2"."""
    ids = _object_names(folder, info)
    seen: dict[str, int] = {}
    names = []
    for n in ids:
        base = display_name(n)
        seen[base] = seen.get(base, 0) + 1
        names.append(base if seen[base] == 1 else f"{base} {seen[base]}")
    return ids, names


def dataset_objects(selected: list[EpisodeRef], scan: Scan | None = None) -> tuple[str, ...]:
    """The union of the selected demos' objects, in the order they first appear (demos in
    selection order, each demo's objects in id order): the slots of the object columns.
    `scan(fn, refs, value)`: where each demo's info.json is read (`Listing.scan`: the run's
    executor; with one 60 MB info.json the driver peaked at 642 MB when it read them all itself,
    164 MB now); in this process by default.

    Why before the run: LeRobot features have one fixed shape, so every row needs the same slots."""
    names: dict[str, None] = {}
    for demo in (scan or in_process)(demo_objects, selected, None):
        names.update(dict.fromkeys(demo or ()))  # None: its worker died; the episode is rejected then
    return bounded_object_list(names, "the selected ClevrSkills demos")


def demo_objects(ref: EpisodeRef, _ctx: Any = None) -> tuple[str, ...]:
    """One demo's object names in id order (a scan task: may run on a worker); none for a demo whose
    info.json cannot be read (it is rejected with the reason when it is annotated)."""
    try:
        info = safe_io.load_json(ref.path / native.INFO, ref.path)
    except (EpisodeError, safe_io.InputFileError):
        return ()
    return tuple(slot_names(ref.path, info)[1]) if isinstance(info, dict) else ()


def object_columns(folder: Path, info: dict[str, Any], num_steps: int, video_size: tuple[int, int] | None,
                   image_size: int | None, objects: tuple[str, ...]) -> dict[str, Any]:
    """The object columns (annotate.labels.objects) of one demo: positions from actors.npy (no slot in
    the scene when it is missing or malformed), and boxes in the stored image's pixels when
    images are stored (`image_size`); a box is visible when its mesh box overlaps the frame."""
    ids, names = slot_names(folder, info)
    objects = objects or tuple(names)  # a caller outside a run: this demo's own objects
    positions = None
    actors = _load(folder / ACTORS)
    if actors is not None and actors.ndim == 2 and actors.shape[0] >= num_steps and actors.shape[1] == _ACTOR_WIDTH * len(ids):
        cols = np.array([_ACTOR_WIDTH * k + i for k in range(len(ids)) for i in range(3)], dtype=np.int64)
        positions = actors[:num_steps][:, cols].reshape(num_steps, len(ids), 3).astype(np.float32)
    if image_size is None:
        return shared_columns(names, objects, folder, num_steps, positions)
    boxes = np.zeros((num_steps, len(ids), 4), dtype=np.int64)
    visible = np.zeros((num_steps, len(ids)), dtype=bool)
    if video_size is not None:
        sx, sy = image_size / video_size[0], image_size / video_size[1]
        for k, n in enumerate(ids):
            arr = _load(folder / BOX_DIR / f"{n}.npy")
            if arr is None or arr.shape[1:] != (2, 3) or arr.shape[0] < num_steps:
                continue
            (x1, y1), (x2, y2) = arr[:num_steps, 0, :2].T, arr[:num_steps, 1, :2].T
            b = np.stack([np.floor(x1 * sx), np.floor(y1 * sy), np.ceil(x2 * sx) - 1, np.ceil(y2 * sy) - 1], axis=1)
            b = np.clip(b, 0, image_size - 1).astype(np.int64)
            visible[:, k] = ((x2 > 0) & (y2 > 0) & (x1 < video_size[0]) & (y1 < video_size[1])
                             & (b[:, 2] >= b[:, 0]) & (b[:, 3] >= b[:, 1]))
            boxes[:, k] = b
    return shared_columns(names, objects, folder, num_steps, positions, boxes, visible)


def video_size(path: Path) -> tuple[int, int] | None:
    """(width, height) of an mp4's first video stream, without decoding it."""
    if not path.is_file():
        return None
    import av

    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            return int(stream.width), int(stream.height)
    except (av.FFmpegError, IndexError, OSError):
        return None
