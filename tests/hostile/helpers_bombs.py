"""Shared by the hostile-input tests: a test-only source whose workers wait to be killed from
outside, the killer, and a peak-memory probe for the bomb cases.

The waiting worker makes a kill deterministic: it announces its pid in a file and sleeps; the
killer (a thread of the test process) marks the kill and sends SIGKILL, so the episode is known
to be in flight at that moment, with no race on sleeps.
"""

from __future__ import annotations

import dataclasses
import json
import os
import resource
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from annotate.episode import AnnotatedEpisode, EpisodeRef
from annotate.sources.clevrskills import source as clevr


@dataclass(frozen=True)
class HoldOptions:
    inner: Any
    hold_dir: str
    victims: tuple[str, ...]
    kills: int  # how often each victim's worker is killed: 1 survives its retry, 2 is rejected


def _slug(key: str) -> str:
    return key.replace("/", "__")


def annotate_or_wait(ref: EpisodeRef, options: HoldOptions) -> AnnotatedEpisode:
    """ClevrSkills' annotate_episode, except that a victim's worker waits to be killed."""
    hold = Path(options.hold_dir)
    if ref.key in options.victims and len(list(hold.glob(f"{_slug(ref.key)}.killed.*"))) < options.kills:
        tmp = hold / f".{os.getpid()}.tmp"
        tmp.write_text(ref.key)
        os.replace(tmp, hold / f"{_slug(ref.key)}.{os.getpid()}.pid")
        time.sleep(120)
        raise RuntimeError("the killer never came")
    return clevr.annotate_episode(ref, options.inner)


class Killer(threading.Thread):
    """SIGKILLs every worker that announces itself in `hold_dir`; records (key, pid) per kill."""

    def __init__(self, hold_dir: Path) -> None:
        super().__init__(daemon=True)
        self.hold_dir, self.kills, self._done = hold_dir, [], threading.Event()

    def run(self) -> None:
        n = 0
        while not self._done.is_set():
            for pid_file in sorted(self.hold_dir.glob("*.pid")):
                slug, pid, _ = pid_file.name.rsplit(".", 2)
                n += 1
                os.replace(pid_file, self.hold_dir / f"{slug}.killed.{n}")  # mark first, then kill
                os.kill(int(pid), signal.SIGKILL)
                self.kills.append((slug.replace("__", "/"), int(pid)))
            time.sleep(0.01)

    def stop(self) -> None:
        self._done.set()
        self.join(5)


def hold_spec(options: Any, hold_dir: Path, victims: tuple[str, ...], kills: int):
    """The ClevrSkills source spec with the waiting annotate function in its place."""
    spec = clevr.source_spec(options)
    return dataclasses.replace(spec, annotate=annotate_or_wait,
                               options=HoldOptions(options, str(hold_dir), victims, kills))


def run_cli_measured(args: list[str], cwd: str | Path, timeout: float = 300) -> dict[str, Any]:
    """Run `annotate ARGS` in a child process; its exit code, output, seconds and peak RSS (MB) of
    the child and its workers (the largest of them: ru_maxrss of RUSAGE_CHILDREN)."""
    probe = (
        "import json, resource, subprocess, sys, time\n"
        "t = time.perf_counter()\n"
        "p = subprocess.run([sys.executable, '-c', 'from cli import main; main()', *sys.argv[1:]], capture_output=True, text=True)\n"
        "print(json.dumps({'code': p.returncode, 'out': p.stdout + p.stderr, 'seconds': time.perf_counter() - t,\n"
        "                  'peak_mb': resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}))\n"
    )
    env = {**os.environ, "COLUMNS": "200", "PYTHONPATH": str(cwd)}
    res = subprocess.run([sys.executable, "-c", probe, *map(str, args)], cwd=cwd, env=env, capture_output=True,
                         text=True, timeout=timeout)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def peak_rss_mb_self() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
