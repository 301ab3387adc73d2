"""Camera frames of the kept steps: from mp4 streams (PyAV) or from stored image bytes.

Only the frames of steps that survive resampling and the no-motion filter are converted, one in
six or fewer at 60 Hz, so a frame is decoded (the codec needs every frame up to it) but only the
kept ones are converted to RGB, resized and JPEG-encoded. A LeRobot v3.0 mp4 holds many episodes
back to back; an episode's frame at timestamp t sits at `from_timestamp + t` in the file, the
convention lerobot's own reader uses.
"""

from __future__ import annotations

import io
from pathlib import Path

import av
import numpy as np
from av.video.reformatter import Interpolation
from PIL import Image

from annotate.episode import EpisodeError
from annotate.video import check_frame_size, jpeg_bytes, video_stream


def video_frames_at(path: Path, times_s: np.ndarray, size: int | None, tolerance_s: float) -> list[bytes]:
    """JPEGs of the frames nearest to each time (seconds in the file), resized to size x size when
    `size` is given; EpisodeError when a time has no frame within `tolerance_s`."""
    times = np.asarray(times_s, dtype=np.float64)
    if times.size == 0:
        return []
    if np.any(np.diff(times) < 0):
        raise ValueError("times must be sorted")
    if not path.exists():
        raise EpisodeError(path, "missing video file (use --images none for labels only)")
    out: list[bytes] = []
    try:
        with av.open(str(path)) as container:
            stream = video_stream(container)
            stream.thread_type = "AUTO"
            start = max(float(times[0]) - 1.0, 0.0)
            if start > 0 and stream.time_base is not None:
                container.seek(int(start / stream.time_base), stream=stream, backward=True)
            prev = None  # (time, frame)
            j = 0
            for frame in container.decode(stream):
                ft = float(frame.time)
                while j < len(times) and ft >= times[j]:
                    best = frame if prev is None or abs(ft - times[j]) <= abs(prev[0] - times[j]) else prev[1]
                    best_t = float(best.time)
                    if abs(best_t - times[j]) > tolerance_s:
                        raise EpisodeError(path, f"no video frame within {tolerance_s:.3f} s of {times[j]:.3f} s (nearest {best_t:.3f} s)")
                    out.append(_jpeg_of_frame(best, size))
                    j += 1
                if j == len(times):
                    break
                prev = (ft, frame)
            # Times past the last frame: the last frame may still be close enough.
            while j < len(times) and prev is not None and abs(prev[0] - times[j]) <= tolerance_s:
                out.append(_jpeg_of_frame(prev[1], size))
                j += 1
    except EpisodeError:
        raise
    except Exception as exc:  # PyAV raises a family of FFmpeg errors; all mean a broken video
        raise EpisodeError(path, f"cannot decode video ({type(exc).__name__}: {exc})") from None
    if j < len(times):
        raise EpisodeError(path, f"the video ends before {times[j]:.3f} s ({len(times) - j} kept steps have no frame)")
    return out


def _jpeg_of_frame(frame: av.VideoFrame, size: int | None) -> bytes:
    check_frame_size(frame.width, frame.height)
    if size is None:
        return jpeg_bytes(frame.to_ndarray(format="rgb24"))
    return jpeg_bytes(frame.reformat(width=size, height=size, format="rgb24", interpolation=Interpolation.AREA).to_ndarray())


def image_bytes_to_jpeg(data: bytes, size: int, where: Path) -> bytes:
    """A stored image (PNG / JPEG bytes, LeRobot's struct{bytes, path}) resized to a JPEG."""
    try:
        with Image.open(io.BytesIO(data)) as im:
            check_frame_size(*im.size, what="image")  # from the header, before decoding
            rgb = im.convert("RGB").resize((size, size), Image.Resampling.BOX)
            return jpeg_bytes(np.asarray(rgb))
    except Exception as exc:
        raise EpisodeError(where, f"cannot decode a stored image ({type(exc).__name__}: {exc})") from None


def video_frames_by_index(path: Path, indices: np.ndarray, size: int | None) -> list[bytes]:
    """JPEGs of frames number `indices` (sorted) of a video whose frame i is recording row i."""
    wanted = np.asarray(indices, dtype=np.int64)
    if not path.exists():
        raise EpisodeError(path, "missing video file (use --images none for labels only)")
    out: list[bytes] = []
    j = 0
    try:
        with av.open(str(path)) as container:
            stream = video_stream(container)
            stream.thread_type = "AUTO"
            for i, frame in enumerate(container.decode(stream)):
                if j == len(wanted):
                    break
                if i == wanted[j]:
                    out.append(_jpeg_of_frame(frame, size))
                    j += 1
    except Exception as exc:
        raise EpisodeError(path, f"cannot decode video ({type(exc).__name__}: {exc})") from None
    if j < len(wanted):
        raise EpisodeError(path, f"the video has fewer frames than the recording has rows (frame {int(wanted[j])} is missing); "
                                 "frame i must show recording row i")
    return out
