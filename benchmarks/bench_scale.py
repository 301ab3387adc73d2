"""Open-X scale on one machine: 10,000 and 100,000 short LeRobot v3.0 episodes, labels only.

The input: a synthetic LeRobot v3.0 dataset of N episodes of ~30 frames, end-effector pose +
gripper, 2 Hz (`annotate.synth.teleop_many`).

Each configuration runs `annotate teleop` as a fresh child process with the gripper levels given
(the polarity inference is another issue's) and prints, from the child itself:
  listing    `list_episodes` (on the executor)                       seconds
  map        annotating + staging + the data files (run record)      seconds
  wall       the run, from before listing to the manifest            seconds
  wall/map   the whole run over the map's own
  cli s      wall outside `pipeline.run`: Python start-up, imports, listing, options, the summary
  meta s     the driver's meta files and manifest after the map (`Assembler.finish`)
  cleanup s  the staging folder removed
  drv ms/ep  the driver process's own CPU (user + sys, getrusage SELF: the workers are other
             processes) over the whole command (Python start-up and imports included), per episode
  run ms/ep  the same over `pipeline.run` only (the scan, the map, the meta files, the manifest)
  rss MB     the driver's peak RSS (ru_maxrss), and its peak per phase (sampled from /proc)
and the machine's load average before the run. Ratios: RSS at each N over the smallest N, the
2-worker map over the 1-worker map.

    .venv/bin/python benchmarks/bench_scale.py --episodes 10000 100000 --workers 1 2 --one-worker-max 10000
    .venv/bin/python benchmarks/bench_scale.py --episodes 10000 --workers 1 2 --repeats 5   # the speed-up
    .venv/bin/python benchmarks/bench_scale.py --quick          # 2000 episodes, to try it
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from annotate.synth.teleop_many import FPS, make_dataset  # noqa: E402
from tables import table  # noqa: E402


CHILD = r"""
import json, resource, sys, threading, time
t0 = time.perf_counter()
listed = {'phase': 'start-up'}
peaks = {}
def rss_mb():
    with open('/proc/self/status') as f:
        for line in f:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024
def sample():  # the driver's RSS every 50 ms, its peak per phase
    while True:
        phase, now = listed['phase'], rss_mb()
        peaks[phase] = max(peaks.get(phase, 0), now)
        time.sleep(0.05)
threading.Thread(target=sample, daemon=True).start()
def phase(name, fn):
    def wrapper(*a, **k):
        listed['phase'] = name
        t = time.perf_counter()
        try:
            return fn(*a, **k)
        finally:
            listed[name + '_s'] = listed.get(name + '_s', 0) + time.perf_counter() - t
            listed['phase'] = name + ' done'
    return wrapper
import annotate.commands.common as common
from annotate.sources.teleop import source as tsource
tsource.TeleopSource.list_episodes = phase('listing', tsource.TeleopSource.list_episodes)
import annotate.pipeline as pipeline
orig_run = pipeline.run
def cpu():
    ru = resource.getrusage(resource.RUSAGE_SELF); return ru.ru_utime + ru.ru_stime
def run(*a, **k):
    c = cpu(); r = phase('run', orig_run)(*a, **k)
    listed['run_cpu_s'] = cpu() - c; return r
pipeline.run = run
common.run = run
from annotate.shards import dataset, staging
dataset.Assembler.finish = phase('meta', dataset.Assembler.finish)  # meta files and manifest, after the map
staging.Staging.remove = phase('cleanup', staging.Staging.remove)  # the staging folder dropped
from cli import main
sys.argv = ['annotate'] + sys.argv[1:]
code = 0
try:
    main()
except SystemExit as e:
    code = e.code or 0
wall = time.perf_counter() - t0
ru = resource.getrusage(resource.RUSAGE_SELF)
print('RESULT ' + json.dumps({'code': code, 'wall_s': wall, 'listing_s': listed.get('listing_s'),
      'run_cpu_s': listed.get('run_cpu_s'), 'run_s': listed.get('run_s'), 'finish_s': listed.get('meta_s'),
      'cleanup_s': listed.get('cleanup_s'), 'rss_phases': peaks,
      'cpu_s': ru.ru_utime + ru.ru_stime, 'rss_mb': ru.ru_maxrss / 1024}), file=sys.stderr)
"""


def run_child(src: Path, out: Path, workers: int, executor: str = "local", extra: tuple[str, ...] = ()) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"}
    load = os.getloadavg()[0]
    res = subprocess.run([sys.executable, "-c", CHILD, "teleop", "--input", str(src), "--out", str(out),
                          "--images", "none", "--fps-out", str(FPS), "--max-gap-s", "1",
                          "--gripper-open-value", "1", "--gripper-closed-value", "0",
                          "--executor", executor, "--workers", str(workers), "--quiet", *extra],
                         cwd=ROOT, env=env, capture_output=True, text=True)
    line = [x for x in res.stderr.splitlines() if x.startswith("RESULT ")]
    if not line or json.loads(line[-1][7:])["code"] not in (0, 3):
        raise SystemExit(f"the run failed:\n{res.stderr[-4000:]}")
    out_row = json.loads(line[-1][7:])
    manifest = json.loads((out / "meta/manifest.json").read_text())
    out_row.update(load=load, map_s=manifest["run"]["map_s"], episodes=manifest["counts"]["annotated"],
                   rejected=manifest["counts"]["rejected"], elapsed_s=manifest["run"]["elapsed_s"])
    return out_row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument("--workers", type=int, nargs="+", default=[2])
    ap.add_argument("--executor", default="local")
    ap.add_argument("--quick", action="store_true", help="2000 episodes, 1 and 2 workers")
    ap.add_argument("--repeats", type=int, default=1,
                    help="run each configuration this many times, the configurations of one input round-robin "
                         "(this shared machine's speed drifts by ~5%% over minutes); speed-ups of the median maps "
                         "and of each round's pair")
    ap.add_argument("--keep", type=Path, help="make the inputs here and keep them (reused when present)")
    ap.add_argument("--one-worker-max", type=int, default=None, metavar="N",
                    help="run the 1-worker configuration only on inputs of at most N episodes (the speed-up is "
                         "measured there; a 1-worker run of 100k episodes adds ~6 min)")
    args = ap.parse_args()
    if args.quick:
        args.episodes, args.workers = [2000], [1, 2]
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="hyt-scale-"))
    rows, runs = [], {}
    try:
        for n in args.episodes:
            src = work / f"in-{n}"
            if not (src / "meta/info.json").exists():
                t = time.perf_counter()
                make_dataset(src, n)
                print(f"made {n} episodes in {time.perf_counter() - t:.1f} s: {src}", flush=True)
            for _, w in itertools.product(range(args.repeats), args.workers):
                if w == 1 and args.one_worker_max is not None and n > args.one_worker_max:
                    continue
                r = run_child(src, work / f"out-{n}-{w}", w, args.executor)
                runs.setdefault((n, w), []).append(r)
                rows.append([str(n), f"{args.executor} w{w}", f"{r['load']:.2f}", f"{r['listing_s']:.2f}", f"{r['map_s']:.1f}",
                             f"{r['wall_s']:.1f}", f"{r['wall_s'] / r['map_s']:.2f}", f"{r['wall_s'] - r['run_s']:.1f}",
                             f"{r['finish_s']:.2f}", f"{r['cleanup_s']:.2f}",
                             f"{1000 * r['cpu_s'] / max(n, 1):.3f}", f"{1000 * r['run_cpu_s'] / max(n, 1):.3f}",
                             f"{r['rss_mb']:.0f}", str(r["rejected"])])
                print(" ".join(rows[-1]), flush=True)
        table("Open-X scale, labels only (teleop, LeRobot v3.0, ~30 frames per episode)",
              ["episodes", "config", "load", "listing s", "map s", "wall s", "wall/map", "cli s", "meta s", "cleanup s",
               "drv ms/ep", "run ms/ep", "rss MB",
               "rejected"], rows)
        # each configuration's median run (by map time), for the ratios and the memory table
        results = {k: sorted(v, key=lambda r: r["map_s"])[len(v) // 2] for k, v in runs.items()}
        ratios = []
        small = min(args.episodes)
        for (n, w), r in sorted(results.items()):
            line = [str(n), f"w{w}", str(len(runs[(n, w)])), f"{r['map_s']:.1f}",
                    f"{r['rss_mb'] / results[(small, w)]['rss_mb']:.2f}"]
            one = results.get((n, 1))
            line.append(f"{one['map_s'] / r['map_s']:.2f}x" if one else "-")
            if one and len(runs[(n, w)]) > 1:  # each round's 1-worker run over the same round's run
                paired = sorted(a["map_s"] / b["map_s"] for a, b in zip(runs[(n, 1)], runs[(n, w)]))
                line.append(f"{paired[len(paired) // 2]:.2f}x ({paired[0]:.2f}-{paired[-1]:.2f}x)")
            else:
                line.append("-")
            ratios.append(line)
        table("Driver peak RSS (MB) per phase (sampled every 50 ms; 'X done': after X, until the next phase)",
              ["episodes", "config", "peaks"],
              [[str(n), f"w{w}", "  ".join(f"{k} {v:.0f}" for k, v in r["rss_phases"].items())]
               for (n, w), r in sorted(results.items())])
        table("Ratios (medians of the repeats)", ["episodes", "workers", "runs", "median map s", f"rss / rss at {small}",
                                                  "speed-up (median maps)", "per round: median (range)"], ratios)
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
