"""Steps done inside the episodes being worked on, from any worker to the run's progress bar.

An episode is the unit of work, but one LIBERO replay or one simulated demo takes tens of
seconds, so a bar counted in episodes sits at 0/1 and then reports a rate of nothing. The
per-step loops call `report(done, total)`; it writes one tiny JSON file per process
(`<host>-<pid>.json`, atomically, at most four times a second) into the folder named by
HYT_PROGRESS_DIR, and does nothing when that is unset (nobody listens). Files rather than a
queue, so that the same channel works for a local process pool (which inherits the variable),
inline runs, and tasks on other hosts writing to the same output folder. The parent polls the
folder (`listening`) and shows steps, a steps rate and an ETA from steps.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path

ENV = "HYT_PROGRESS_DIR"
INTERVAL_S = 0.25
_MAX_FILE_BYTES = 256
_last = {"time": 0.0, "total": -1}


def report(done: int, total: int) -> None:
    """`done` of `total` steps of the episode this process works on (a no-op nobody listens to)."""
    folder = os.environ.get(ENV)
    if not folder:
        return
    now = time.monotonic()
    if done < total and total == _last["total"] and now - _last["time"] < INTERVAL_S:
        return
    _last["time"], _last["total"] = now, total
    path = Path(folder) / f"{socket.gethostname()}-{os.getpid()}.json"
    tmp = path.with_suffix(".tmp")
    try:
        tmp.write_text(json.dumps({"done": int(done), "total": int(total)}))
        os.replace(tmp, path)
    except OSError:
        pass  # progress is a courtesy: it never fails an episode


@dataclass
class Steps:
    """What the step reports say so far: steps of the episodes seen to finish, and of those in flight."""

    finished_steps: int = 0
    finished: int = 0
    done: int = 0
    total: int = 0
    running: int = 0


class StepChannel:
    """The parent's side: reads every process's file and credits an episode's steps once, when
    its file shows it complete or shows the next episode of that process starting."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.last: dict[str, tuple[int, int, bool]] = {}  # file -> (done, total, credited)
        self.steps = Steps()

    def poll(self) -> Steps:
        s = self.steps
        s.done = s.total = s.running = 0
        try:
            entries = sorted(self.folder.glob("*.json"))
        except OSError:
            return replace(s)
        for path in entries:
            try:
                with open(path, "rb") as f:
                    record = json.loads(f.read(_MAX_FILE_BYTES))
                d, t = int(record["done"]), int(record["total"])
            except (OSError, ValueError, KeyError, TypeError):
                continue
            previous = self.last.get(path.name)
            credited = False
            if previous is not None:
                pd, pt, pc = previous
                if (t, d) != (pt, pd) and (t != pt or d < pd):  # the process moved on to another episode
                    if not pc:
                        s.finished_steps, s.finished = s.finished_steps + pt, s.finished + 1
                else:
                    credited = pc
            if d >= t and not credited:
                s.finished_steps, s.finished = s.finished_steps + t, s.finished + 1
                credited = True
            elif d < t:
                s.done, s.total, s.running = s.done + d, s.total + t, s.running + 1
            self.last[path.name] = (d, t, credited)
        return replace(s)


@contextmanager
def listening(folder: Path, on_poll: Callable[[Steps], None]) -> Iterator[None]:
    """Collect step reports into `folder` while the block runs, calling `on_poll(steps)` a few
    times a second from a background thread."""
    folder.mkdir(parents=True, exist_ok=True)
    previous = os.environ.get(ENV)
    os.environ[ENV] = str(folder)
    stop = threading.Event()
    channel = StepChannel(folder)

    def poll() -> None:
        while not stop.wait(INTERVAL_S):
            on_poll(channel.poll())

    thread = threading.Thread(target=poll, name="hyt-progress", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
        if previous is None:
            os.environ.pop(ENV, None)
        else:
            os.environ[ENV] = previous
        shutil.rmtree(folder, ignore_errors=True)


def rate_text(count: int, seconds: float, unit: str) -> str:
    """'2.5 episodes/s', or '14.2 s/episode' below one a second; never '0.0' for work done."""
    if count <= 0 or seconds <= 0:
        return "-"
    per_s = count / seconds
    return f"{per_s:.1f} {unit}s/s" if per_s >= 1 else f"{seconds / count:.1f} s/{unit}"


def eta_text(seconds: float | None) -> str:
    if seconds is None or seconds != seconds or seconds < 0:
        return "-:--:--"
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class StepsBar:
    """A second row under a run's bar: steps done, a steps rate and an ETA from steps, the
    episodes not yet started counted at the mean length of those seen so far. It appears with
    the first step report (sources that report none keep the one bar)."""

    def __init__(self, bar, episodes: int, started: float, episodes_task=None) -> None:  # type: ignore[no-untyped-def]
        self.bar, self.episodes, self.started, self.episodes_task = bar, episodes, started, episodes_task
        self.task = None
        self.first = (started, 0)
        self.lock = threading.Lock()

    def poll(self, s: Steps) -> None:
        with self.lock:
            if self.task is None and not (s.done or s.finished_steps):
                return
            done = s.finished_steps + s.done
            seen = s.finished + s.running
            mean = (s.finished_steps + s.total) / seen if seen else 0.0
            total = max(done, s.finished_steps + s.total + int(mean * max(self.episodes - seen, 0)))
            now = time.perf_counter()
            if self.task is None:  # rates from the first step seen: scene building is not stepping
                self.first = (now, done)
            counted, elapsed = done - self.first[1], now - self.first[0]
            eta = (total - done) / (counted / elapsed) if counted > 0 and elapsed > 0 else None
            fields = dict(count=f"{done}/{total} steps", rate=rate_text(counted, elapsed, "step"), eta=eta_text(eta),
                          rejected="")
            if self.task is None:
                self.task = self.bar.add_task("  steps", total=max(total, 1), completed=done, **fields)
            else:
                self.bar.update(self.task, total=max(total, 1), completed=done, **fields)
            if self.episodes_task is not None:
                self.bar.update(self.episodes_task, eta=fields["eta"])
