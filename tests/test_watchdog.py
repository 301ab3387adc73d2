"""The per-process watchdog that ends a worker stuck past an item's deadline (in C code, where the
alarm cannot reach it). It is one thread for the whole process: a thread per item cost the pool
two context switches per episode."""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time


def _child(body: str) -> subprocess.CompletedProcess[str]:
    code = "import os, threading, time\nfrom annotate.executors.base import _Watchdog\n" + textwrap.dedent(body)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)


def _watchdogs() -> str:
    return "sum(t.name == 'hyt-item-watchdog' for t in threading.enumerate())"


def test_a_moving_deadline_never_fires_and_one_thread_serves_every_item():
    res = _child(f"""
        w = _Watchdog()
        end = time.monotonic() + 1.0
        items = 0
        while time.monotonic() < end:  # items of 1 ms under a 0.2 s limit, for five times the limit
            w.arm(0.2)
            time.sleep(0.001)
            w.disarm()
            items += 1
        print(items, {_watchdogs()})
    """)
    assert res.returncode == 0, res.stderr
    items, threads = map(int, res.stdout.split())
    assert items > 100 and threads == 1


def test_an_item_past_its_deadline_ends_the_process_even_when_armed_long_before():
    t0 = time.monotonic()
    res = _child("""
        w = _Watchdog()
        w.arm(30)       # the thread now sleeps towards a far deadline ...
        w.disarm()
        w.arm(0.3)      # ... and an earlier one must wake it
        time.sleep(20)  # stuck: no Python handler runs here
        print("survived")
    """)
    assert res.returncode == -signal.SIGKILL and "survived" not in res.stdout
    assert time.monotonic() - t0 < 10


def test_a_forked_child_gets_its_own_watchdog():
    res = _child(f"""
        w = _Watchdog()
        w.arm(30)
        pid = os.fork()
        if pid == 0:
            w.arm(0.2)
            time.sleep(20)
            os._exit(0)
        _, status = os.waitpid(pid, 0)
        w.disarm()
        print(os.WIFSIGNALED(status) and os.WTERMSIG(status), {_watchdogs()})
    """)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == [str(int(signal.SIGKILL)), "1"]
