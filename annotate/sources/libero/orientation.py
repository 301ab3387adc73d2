"""Image orientation of LIBERO frames, and the pixel coordinates that go with it.

LIBERO stores camera frames as OpenGL reads them, bottom row first, so a stored frame looks
upside down (the RAW frame). Three orientations are offered for the dataset, and the boxes and
gripper pixel are always written in the orientation of the images they sit beside:

- openvla (default): raw[::-1, ::-1], upright and mirrored left-right. OpenVLA, OpenVLA-OFT and
  ECoT train and evaluate on LIBERO in this orientation, so models fine-tuned from them see
  frames the way they were pre-trained.
- upright: raw[::-1], the true camera view.
- raw: as stored.

A raw pixel (col c, row r) of an H x W frame is (c, H-1-r) upright and (W-1-c, H-1-r) openvla.
"""

from __future__ import annotations

from enum import Enum

import numpy as np


class Orientation(str, Enum):
    openvla = "openvla"
    upright = "upright"
    raw = "raw"


def _flips(o: Orientation) -> tuple[bool, bool]:
    """(flip rows, flip columns) that take the raw frame to `o`."""
    return {Orientation.openvla: (True, True), Orientation.upright: (True, False), Orientation.raw: (False, False)}[Orientation(o)]


def orient_images(raw: np.ndarray, o: Orientation) -> np.ndarray:
    """Frames (..., H, W, C) from raw to `o` (a view)."""
    rows, cols = _flips(o)
    out = raw
    if rows:
        out = out[..., ::-1, :, :]
    if cols:
        out = out[..., :, ::-1, :]
    return out


def orient_points(cols_rows: np.ndarray, size: int, o: Orientation) -> np.ndarray:
    """Integer raw (col, row) pixels (..., 2) -> [u, v] = (col, row) in `o`."""
    rows, cols = _flips(o)
    p = np.array(cols_rows, dtype=np.int32, copy=True)
    if cols:
        p[..., 0] = size - 1 - p[..., 0]
    if rows:
        p[..., 1] = size - 1 - p[..., 1]
    return p


def orient_boxes(boxes: np.ndarray, size: int, o: Orientation) -> np.ndarray:
    """Raw [x1, y1, x2, y2] (..., 4) inclusive boxes -> the same boxes in `o` (x1 <= x2, y1 <= y2)."""
    rows, cols = _flips(o)
    b = np.array(boxes, dtype=np.int32, copy=True)
    if cols:
        b[..., [0, 2]] = size - 1 - b[..., [2, 0]]
    if rows:
        b[..., [1, 3]] = size - 1 - b[..., [3, 1]]
    return b
