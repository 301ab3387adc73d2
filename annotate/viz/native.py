"""Spawn the native Rerun viewer on this machine and stream a recording into it.

Like `rr.spawn`, but the viewer is started by annotate: from the wheel's own executable (no
PATH lookup), listening on 127.0.0.1 only, with analytics disabled (offline.py), in its own
session so it outlives `annotate view`. The recording is then sent over gRPC and flushed; the
viewer keeps it after annotate exits.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable, Sequence

import rerun as rr
import rerun.blueprint as rrb

from annotate.viz.offline import RerunUnavailable, free_port, offline_env, rerun_binary, wait_for_port

HOST = "127.0.0.1"


def display_problem() -> str | None:
    """Why a native window cannot open here, or None when it can (Linux needs X11 or Wayland)."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return ("no display to open the native viewer on (DISPLAY and WAYLAND_DISPLAY are unset); "
                "use --web to view it in a browser (tunnel the port over ssh), or --save FILE.rrd and open "
                "the file elsewhere with `rerun FILE.rrd`")
    return None


def spawn_viewer(port: int | None = None, extra_args: Sequence[str] = (), timeout_s: float = 30.0) -> tuple[subprocess.Popen[bytes], str]:
    """Start a native viewer; return it and the gRPC URL it listens on.

    `extra_args` go to the rerun executable as they are (e.g. `--memory-limit 8GB`).
    """
    port = port or free_port()
    viewer = subprocess.Popen(
        [str(rerun_binary()), "--bind", HOST, "--port", str(port), "--expect-data-soon", *extra_args],
        env=offline_env(), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        wait_for_port(port, viewer, timeout_s, "the rerun viewer")
    except RerunUnavailable:
        if viewer.poll() is None:
            viewer.kill()
        raise
    return viewer, f"rerun+http://{HOST}:{port}/proxy"


def stream_to_viewer(url: str, blueprint: rrb.Blueprint, write: Callable[[rr.RecordingStream], None],
                     recording_name: str) -> None:
    """Open a recording connected to the viewer at `url`, let `write` log into it, flush."""
    rec = rr.RecordingStream("hyt-annotate")
    rec.connect_grpc(url, default_blueprint=blueprint)
    rec.send_recording_name(recording_name)
    write(rec)
    rec.flush()
    rec.disconnect()
