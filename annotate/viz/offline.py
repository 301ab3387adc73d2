"""The rerun executable, and an environment in which it sends no analytics.

Rerun's viewer and its web-viewer server read their analytics switch from
`$XDG_CONFIG_HOME/rerun/analytics.json` (written by `rerun analytics disable`) when they start.
Rather than change the user's own Rerun settings behind their back, annotate keeps a private
config folder with analytics disabled and starts every rerun process with XDG_CONFIG_HOME /
XDG_DATA_HOME pointing there: effective in exactly the processes that serve, for every user, on
machines without network. The switch is checked after writing, so a rerun that ignored it would
fail loudly here instead of phoning home.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import time
from pathlib import Path

_INSTALL_HINT = "install the viewer extra: pip install 'hyt-annotate[viz]' (rerun-sdk==0.41.0)"


class RerunUnavailable(RuntimeError):
    """The rerun executable cannot be found or run."""


def rerun_binary() -> Path:
    """The `rerun` executable shipped in the rerun-sdk wheel (package rerun_cli)."""
    try:
        import rerun_cli
    except ImportError:
        raise RerunUnavailable(f"rerun-sdk is not installed; {_INSTALL_HINT}") from None
    path = Path(rerun_cli.__file__).resolve().parent / "rerun"
    if not path.is_file() or not os.access(path, os.X_OK):
        raise RerunUnavailable(f"the rerun executable is missing at {path}; {_INSTALL_HINT}")
    return path


def private_dir() -> Path:
    """Where annotate keeps Rerun's config and data for the processes it starts."""
    cache = Path(os.environ.get("HYT_CACHE", Path.home() / ".cache" / "hyt-annotate"))
    return cache / "rerun"


def offline_env(base: dict[str, str] | None = None) -> dict[str, str]:
    """A copy of the environment in which rerun processes have analytics disabled."""
    folder = private_dir()
    env = dict(os.environ if base is None else base)
    env["XDG_CONFIG_HOME"] = str(folder / "config")
    env["XDG_DATA_HOME"] = str(folder / "data")
    config = folder / "config" / "rerun" / "analytics.json"
    if not _analytics_disabled(config):
        try:
            subprocess.run([str(rerun_binary()), "analytics", "disable"], env=env, check=True,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=60)
        except (OSError, subprocess.SubprocessError) as exc:
            raise RerunUnavailable(f"`rerun analytics disable` failed ({exc}); {_INSTALL_HINT}") from None
        if not _analytics_disabled(config):
            raise RerunUnavailable(f"`rerun analytics disable` did not write {config}; refusing to start a viewer "
                                   f"that might send usage data")
    return env


def _analytics_disabled(config: Path) -> bool:
    try:
        return json.loads(config.read_text()).get("analytics_enabled") is False
    except (OSError, ValueError, AttributeError):
        return False


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for_port(port: int, process: subprocess.Popen[bytes], timeout_s: float, what: str) -> None:
    """Block until `process` listens on 127.0.0.1:`port`; fail if it exits or takes too long."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RerunUnavailable(f"{what} exited with status {process.returncode} before listening on port {port}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.1)
    raise RerunUnavailable(f"{what} did not listen on 127.0.0.1:{port} within {timeout_s:.0f} s")
