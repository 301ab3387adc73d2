"""Executor scaling: local 1 vs 2 workers, Ray 1 vs 2 workers, on the JPEG path and labels only.

120 kinematic ClevrSkills episodes (~12.7k frames, 256 px video), each configuration run as a
fresh `annotate clevrskills` child process, `--repeats` times; the table shows medians. Columns:
  wall       the child's wall clock (Python start-up, listing, executor start, map, finish)
  startup    opening the executor and its workers' warm-up imports (ray.init for Ray), overlapping
             the listing: reported apart, not in the speed-up
  map        annotating and staging every episode; the driver writes the shards meanwhile, in order
  write      the part of map the driver spent appending episodes to the shards
  finish     what is left after the map, serial in the driver: histograms, meta files, the manifest
  speed-up   local 1 worker's (map + finish) over this row's
  eff        worker seconds / (workers x map): how busy the slots were
The machine is shared: the mean load average before each configuration's runs is printed with it, and the
figures are only comparable within one run of this script (ratios are printed from the same run).
Ray overhead per episode = (ray w1 map - local w1 map) / episodes.
Run: .venv/bin/python benchmarks/bench_executors.py [--repeats 3] [--episodes 120] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench_clevrskills import make_input, table  # noqa: E402

CHILD = (
    "import sys, time\n"
    "import annotate.shards.dataset as d\n"
    "orig = d.Assembler.finish\n"
    "def timed(*a, **k):\n"
    "    t = time.perf_counter(); r = orig(*a, **k)\n"
    "    print('FINISH_S', time.perf_counter() - t, file=sys.stderr); return r\n"
    "d.Assembler.finish = timed\n"
    "from cli import main\n"
    "sys.argv = ['annotate'] + sys.argv[1:]\n"
    "try:\n    main()\nexcept SystemExit as e:\n    sys.exit(e.code)\n"
)
CONFIGS = [("local", 1), ("local", 2), ("ray", 1), ("ray", 2)]


def run_once(src: Path, out: Path, executor: str, workers: int, images: str) -> dict[str, float]:
    shutil.rmtree(out, ignore_errors=True)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",
           "RAY_USAGE_STATS_ENABLED": "0"}
    t = time.perf_counter()
    res = subprocess.run([sys.executable, "-c", CHILD, "clevrskills", "--input", str(src), "--out", str(out),
                          "--images", images, "--executor", executor, "--workers", str(workers), "--quiet"],
                         cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if res.returncode != 0:
        raise SystemExit(f"{executor} w{workers} failed:\n{res.stderr[-3000:]}")
    run = json.loads((out / "meta" / "manifest.json").read_text())["run"]
    finish = float([ln for ln in res.stderr.splitlines() if ln.startswith("FINISH_S")][-1].split()[1])
    return {"wall": wall, "startup": run["startup_s"], "map": run["map_s"], "write": run["write_s"],
            "finish": finish, "worker_s": run["worker_seconds"]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "hyt-bench")
    ap.add_argument("--episodes", type=int, default=120)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--images", choices=["jpeg", "none", "both"], default="both")
    ap.add_argument("--quick", action="store_true", help="40 episodes, one repeat (~1 min): a check, not the README table")
    args = ap.parse_args()
    if args.quick:
        args.episodes, args.repeats = 40, 1
    args.cache.mkdir(parents=True, exist_ok=True)
    src = make_input(args.cache, args.episodes, video=True)
    frames = sum(json.loads(p.read_text()).get("elapsed_steps", 0) for p in src.rglob("ep_info.json"))
    print(f"input: {args.episodes} episodes ({frames} frames) in {src}; {os.cpu_count()} CPUs; "
          f"{args.repeats} repeats, medians")
    out = Path(tempfile.mkdtemp(prefix="hyt-bench-exec-"))
    for images in (["jpeg", "none"] if args.images == "both" else [args.images]):
        rows, med = [], {}
        # Round-robin (every configuration once per repeat), so that a load change on this shared
        # machine falls on all of them alike.
        all_runs: dict[tuple[str, int], list[dict[str, float]]] = {c: [] for c in CONFIGS}
        loads: dict[tuple[str, int], list[float]] = {c: [] for c in CONFIGS}
        for _ in range(args.repeats):
            for executor, workers in CONFIGS:
                loads[(executor, workers)].append(os.getloadavg()[0])
                all_runs[(executor, workers)].append(run_once(src, out / "o", executor, workers, images))
        for executor, workers in CONFIGS:
            runs, load = all_runs[(executor, workers)], statistics.mean(loads[(executor, workers)])
            m = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
            med[(executor, workers)] = m
            base = med[("local", 1)]
            work = m["map"] + m["finish"]
            rows.append([f"{executor} w{workers}", f"{load:.2f}", f"{m['wall']:.2f}", f"{m['startup']:.2f}",
                         f"{m['map']:.2f}", f"{m['write']:.2f}", f"{m['finish']:.2f}",
                         f"{(base['map'] + base['finish']) / work:.2f}x", f"{m['worker_s'] / (workers * m['map']):.2f}",
                         " ".join(f"{r['map'] + r['finish']:.2f}" for r in runs)])
        table(f"--images {images}: seconds (median of {args.repeats}; load average {os.getloadavg()[0]:.2f} at the end)",
              ["config", "load", "wall", "startup", "map", "write", "finish", "speed-up", "eff", "map+finish each"], rows)
        over = (med[("ray", 1)]["map"] - med[("local", 1)]["map"]) / args.episodes
        work = {c: med[c]["map"] + med[c]["finish"] for c in med}
        print(f"local w2 / w1 speed-up (map + finish): {work[('local', 1)] / work[('local', 2)]:.2f}x; "
              f"ray w2 / local w2 time: {work[('ray', 2)] / work[('local', 2)]:.2f}; "
              f"Ray overhead per episode (ray w1 map - local w1 map) / N: {over * 1000:+.1f} ms; "
              f"ray startup: {med[('ray', 2)]['startup']:.2f} s")
    shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
