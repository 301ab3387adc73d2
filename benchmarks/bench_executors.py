"""Executor scaling: local 1 vs 2 workers, Ray 1 vs 2 workers, on the JPEG path and labels only.

120 kinematic ClevrSkills episodes (~12.7k frames, 256 px video), each configuration run as a
fresh `annotate clevrskills` child process, `--repeats` times; the table shows medians. Columns:
  wall       the child's wall clock (Python start-up, listing, executor start, map, assembly)
  startup    opening the executor (pool creation; for Ray, ray.init: its own row in the story)
  map        annotating and staging every episode on the executor
  assemble   writing the shards from the staged episodes (serial, in the driver)
  speed-up   local 1 worker's (map + assemble) over this row's
  eff        worker seconds / (workers x map): how busy the slots were
The machine is shared: the load average before each configuration is printed with it, and the
figures are only comparable within one run of this script. Ray overhead per episode =
(ray w1 map - local w1 map) / episodes.
Run: .venv/bin/python benchmarks/bench_executors.py [--repeats 3] [--episodes 120]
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
    "import annotate.pipeline as p\n"
    "orig = p.assemble\n"
    "def timed(*a, **k):\n"
    "    t = time.perf_counter(); r = orig(*a, **k)\n"
    "    print('ASSEMBLE_S', time.perf_counter() - t, file=sys.stderr); return r\n"
    "p.assemble = timed\n"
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
    assemble = float([ln for ln in res.stderr.splitlines() if ln.startswith("ASSEMBLE_S")][-1].split()[1])
    return {"wall": wall, "startup": run["startup_s"], "map": run["map_s"], "assemble": assemble,
            "worker_s": run["worker_seconds"]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "hyt-bench")
    ap.add_argument("--episodes", type=int, default=120)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--images", choices=["jpeg", "none", "both"], default="both")
    args = ap.parse_args()
    args.cache.mkdir(parents=True, exist_ok=True)
    src = make_input(args.cache, args.episodes, video=True)
    frames = sum(json.loads(p.read_text()).get("elapsed_steps", 0) for p in src.rglob("ep_info.json"))
    print(f"input: {args.episodes} episodes ({frames} frames) in {src}; {os.cpu_count()} CPUs; "
          f"{args.repeats} repeats, medians")
    out = Path(tempfile.mkdtemp(prefix="hyt-bench-exec-"))
    for images in (["jpeg", "none"] if args.images == "both" else [args.images]):
        rows, med = [], {}
        for executor, workers in CONFIGS:
            load = os.getloadavg()[0]
            runs = [run_once(src, out / "o", executor, workers, images) for _ in range(args.repeats)]
            m = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
            med[(executor, workers)] = m
            base = med[("local", 1)]
            work = m["map"] + m["assemble"]
            rows.append([f"{executor} w{workers}", f"{load:.2f}", f"{m['wall']:.2f}", f"{m['startup']:.2f}",
                         f"{m['map']:.2f}", f"{m['assemble']:.2f}", f"{(base['map'] + base['assemble']) / work:.2f}x",
                         f"{m['worker_s'] / (workers * m['map']):.2f}",
                         " ".join(f"{r['map'] + r['assemble']:.2f}" for r in runs)])
        table(f"--images {images}: seconds (median of {args.repeats})",
              ["config", "load", "wall", "startup", "map", "assemble", "speed-up", "eff", "map+assemble each"], rows)
        over = (med[("ray", 1)]["map"] - med[("local", 1)]["map"]) / args.episodes
        r2 = med[("ray", 2)]["map"] + med[("ray", 2)]["assemble"]
        l2 = med[("local", 2)]["map"] + med[("local", 2)]["assemble"]
        print(f"Ray overhead per episode (ray w1 map - local w1 map) / N: {over * 1000:+.1f} ms; "
              f"ray w2 / local w2 (map + assemble): {r2 / l2:.2f}; ray.init: {med[('ray', 2)]['startup']:.2f} s")
    shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
