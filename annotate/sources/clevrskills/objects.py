"""Where the objects are, for the viewer and the report: ClevrSkills' projected mesh boxes of
the base camera (`extra/actor_mesh_bbox/base_camera/<name>_<id>.npy`) and the actors' world
positions (`extra/actors.npy`), as two optional columns.

Both are read defensively (exact shapes, finite values, a bounded number of objects, regular
files inside the demo folder); a demo without them gets empty lists, since they are a help for
inspecting labels, not labels. Actors in actors.npy are in creation order, which is the order
of their ids (`yellow cube_13` before `green hexagon_14`).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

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


def object_columns(folder: Path, info: dict[str, Any], num_steps: int, video_size: tuple[int, int] | None,
                   image_size: int | None) -> dict[str, list[list[dict[str, Any]]]]:
    """`object_positions` per step, and `visible_objects` (boxes in the stored image's pixels)
    when images are stored (`image_size`) and the video's size is known."""
    names = _object_names(folder, info)
    out: dict[str, list[list[dict[str, Any]]]] = {}
    actors = _load(folder / ACTORS)
    points: list[list[dict[str, Any]]] = [[] for _ in range(num_steps)]
    if actors is not None and actors.ndim == 2 and actors.shape[0] >= num_steps and actors.shape[1] == _ACTOR_WIDTH * len(names):
        for t in range(num_steps):
            points[t] = [{"name": display_name(n), "xyz": actors[t, _ACTOR_WIDTH * k:_ACTOR_WIDTH * k + 3].astype(np.float32).tolist()}
                         for k, n in enumerate(names)]
    out["object_positions"] = points
    if image_size is None:
        return out
    boxes: list[list[dict[str, Any]]] = [[] for _ in range(num_steps)]
    if video_size is not None:
        sx, sy = image_size / video_size[0], image_size / video_size[1]
        for n in names:
            arr = _load(folder / BOX_DIR / f"{n}.npy")
            if arr is None or arr.shape[1:] != (2, 3) or arr.shape[0] < num_steps:
                continue
            for t in range(num_steps):
                (x1, y1, _), (x2, y2, _) = arr[t]
                b = [int(np.floor(x1 * sx)), int(np.floor(y1 * sy)), int(np.ceil(x2 * sx)) - 1, int(np.ceil(y2 * sy)) - 1]
                b = [min(max(v, 0), image_size - 1) for v in b]
                if x2 > 0 and y2 > 0 and x1 < video_size[0] and y1 < video_size[1] and b[2] >= b[0] and b[3] >= b[1]:
                    boxes[t].append({"name": display_name(n), "bbox": b})
    out["visible_objects"] = boxes
    return out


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
