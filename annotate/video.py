"""Video frames in and out (PyAV), and JPEG frames for the dataset (Pillow).

Decoding resizes inside FFmpeg's swscale (area filter) while converting to RGB, so a frame is
touched once on its way from the mp4 to the JPEG the dataset stores.
"""

from __future__ import annotations

import io
import os
from collections.abc import Iterable, Iterator
from pathlib import Path

import av
import numpy as np
from av.video.reformatter import Interpolation
from PIL import Image

JPEG_QUALITY = 90
# The largest frame a camera stream may declare: 4K cameras fit (8.3 MP); a file that declares
# more is refused before a frame is decoded, since one decoded frame would cost 3 bytes a pixel.
MAX_FRAME_PIXELS = 4096 * 4096


class FrameTooLarge(ValueError):
    """A video or image declares frames larger than MAX_FRAME_PIXELS."""


def check_frame_size(width: int, height: int, what: str = "video") -> None:
    if width <= 0 or height <= 0 or width * height > MAX_FRAME_PIXELS:
        raise FrameTooLarge(f"{what} declares {width}x{height} frames, more than the {MAX_FRAME_PIXELS:,} pixels "
                            "a camera frame may have")


def decode_threads() -> int:
    """FFmpeg decode threads for this process: HYT_WORKER_THREADS, or 0 (FFmpeg picks, every core)."""
    try:
        return max(0, int(os.environ.get("HYT_WORKER_THREADS", "0")))
    except ValueError:
        return 0


def video_stream(container: "av.container.InputContainer") -> "av.video.stream.VideoStream":
    """The first video stream of an opened file, its declared frame size checked."""
    if not container.streams.video:
        raise ValueError("no video stream in the file")
    stream = container.streams.video[0]
    check_frame_size(stream.codec_context.width, stream.codec_context.height)
    return stream


def decode_frames(path: str | Path, size: int | None = None) -> Iterator[np.ndarray]:
    """RGB uint8 frames (H, W, 3) of a video, resized to size x size when `size` is given."""
    with av.open(str(path)) as container:
        stream = video_stream(container)
        stream.thread_type = "AUTO"
        # The executors set HYT_WORKER_THREADS to cpus // workers: with FFmpeg's default (every core)
        # one worker already decodes on all cores, and two oversubscribe. Decoding is bit-exact
        # whatever the count, so this changes speed only.
        stream.thread_count = decode_threads()
        for frame in container.decode(stream):
            check_frame_size(frame.width, frame.height)  # a stream may change size mid-file
            if size is None:
                yield frame.to_ndarray(format="rgb24")
            else:
                yield frame.reformat(width=size, height=size, format="rgb24", interpolation=Interpolation.AREA).to_ndarray()


def write_mp4(path: str | Path, frames: Iterable[np.ndarray], fps: int = 20, pix_fmt: str = "yuv444p", crf: int = 18) -> int:
    """Encode RGB frames as H.264 (ClevrSkills writes its cameras as yuv444p mp4). Returns the count."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    with av.open(str(path), mode="w") as container:
        stream = None
        for rgb in frames:
            if stream is None:
                stream = container.add_stream("libx264", rate=fps)
                stream.height, stream.width = rgb.shape[:2]
                stream.pix_fmt = pix_fmt
                stream.options = {"crf": str(crf), "preset": "fast"}
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb, dtype=np.uint8), format="rgb24")
            for packet in stream.encode(frame):
                container.mux(packet)
            n += 1
        if stream is not None:
            for packet in stream.encode():
                container.mux(packet)
    return n


def jpeg_bytes(rgb: np.ndarray, quality: int = JPEG_QUALITY) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


def jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a JPEG's SOF header without decoding it; None if it is not a JPEG."""
    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 9 < len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        length = int.from_bytes(data[i + 2 : i + 4], "big")
        if marker in (0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF):
            h = int.from_bytes(data[i + 5 : i + 7], "big")
            w = int.from_bytes(data[i + 7 : i + 9], "big")
            return w, h
        i += 2 + length
    return None
