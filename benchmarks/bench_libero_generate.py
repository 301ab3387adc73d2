"""Wall time of `annotate libero generate` at 1 vs N workers on this machine, and whether the bytes agree.

Runs the CLI (a subprocess per run, as a user would) for the same small job at each worker count
into a scratch folder, one run at a time, and prints one row per run: wall seconds, attempts,
failures, simulated steps, seconds per step, speed-up over the first row, and whether the files
equal the first row's byte for byte. Each attempt is one rollout from one initial state (scene
build ~45 s on a loaded box, then ~1-2 s per recorded step: two camera renders and a
segmentation render), so the job is small: the defaults take ~10-15 minutes here. The machine
is shared: the load average is printed before and after every run.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_libero_generate.py --demos 2 --seed 2 --workers 1 2
    LP_NUM_THREADS=1 PYTHONPATH=. ...  # one llvmpipe render thread per worker (see README)

Measured here (load average 1.8-4.2 from other users): 137.1 s at 1 worker, 126.5 s at 2 (1.08x);
with LP_NUM_THREADS=1, 133.0 s and 104.4 s (1.27x); same bytes in every run.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def run(args: argparse.Namespace, workers: int, out: Path) -> dict[str, object]:
    cmd = [sys.executable, "-c", "from cli import main; main()", "libero", "generate", "--suite", args.suite,
           "--task", str(args.task), "--demos", str(args.demos), "--seed", str(args.seed), "--variant", args.variant,
           "--workers", str(workers), "--executor", args.executor, "--out", str(out), "--quiet"]
    env = os.environ | {"PYTHONPATH": str(REPO), "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"}
    before = _load()
    start = time.perf_counter()
    res = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - start
    if res.returncode not in (0, 3):
        sys.exit(f"workers {workers}: exit {res.returncode}\n{res.stdout[-2000:]}\n{res.stderr[-2000:]}")
    phases = json.loads(next(out.glob("*_demo.phases.json")).read_text())
    steps = sum(d["rollout_steps"] for d in phases["demos"].values())
    failed = len(phases.get("failed_attempts", []))
    return {"workers": workers, "wall": wall, "kept": len(phases["demos"]), "failed": failed,
            "steps_kept": steps, "load_before": before, "load_after": _load(), "files": _files(out)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="libero_spatial")
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--demos", type=int, default=2)
    ap.add_argument("--seed", type=int, default=2, help="First initial state (task 0's states 2 and 3 both succeed).")
    ap.add_argument("--variant", default="original", choices=("original", "openvla"))
    ap.add_argument("--executor", default="local", choices=("local", "ray"))
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench-libero-gen-"))
    rows = []
    try:
        for w in args.workers:
            rows.append(run(args, w, root / f"w{w}"))
            r = rows[-1]
            print(f"  workers {w}: {r['wall']:.1f} s (load {r['load_before']} -> {r['load_after']})", flush=True)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    base = rows[0]
    print(f"\nannotate libero generate --suite {args.suite} --task {args.task} --demos {args.demos} "
          f"--variant {args.variant} --executor {args.executor}; {os.cpu_count()} CPUs")
    print("| workers | wall s | kept | failed | steps (kept demos) | s/step (wall) | speed-up | same bytes | load before -> after |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        same = "yes" if r["files"] == base["files"] else "NO"
        per_step = r["wall"] / max(1, r["steps_kept"])
        print(f"| {r['workers']} | {r['wall']:.1f} | {r['kept']} | {r['failed']} | {r['steps_kept']} | {per_step:.2f} | "
              f"{base['wall'] / r['wall']:.2f}x | {same} | {r['load_before']} -> {r['load_after']} |")


if __name__ == "__main__":
    main()
