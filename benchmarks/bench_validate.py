"""What the content checks of `annotate validate` and the readers' open check cost.

Annotates kinematic ClevrSkills-layout episodes with --images jpeg (224 px, the default) once into
a cache folder, then times, on that dataset: the whole `validate_dataset`, and its three content
checks alone (SHA-256 of every file, decoding every JPEG, recomputing the stats), next to the bare
floor of reading every data file once; and `open_for_reading` (what HyTDataset / preview / view
run before reading) next to ShardReader's own footer scan. Prints MB/s and ratios.
Run: .venv/bin/python benchmarks/bench_validate.py [--episodes 60]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from annotate.shards.dataset import data_files, dataset_files  # noqa: E402
from annotate.shards.dataset_open import open_for_reading  # noqa: E402
from annotate.hyt.shards import ShardReader  # noqa: E402
from annotate.synth import clevrskills_kinematic as kinematic  # noqa: E402
from annotate.shards.validate import _Problems, _read_episodes_meta, validate_dataset  # noqa: E402
from annotate.shards.validate_content import check_file_digests, check_images, check_stats  # noqa: E402


def timed(fn, repeat: int = 1) -> float:
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=60)
    args = parser.parse_args()
    cache = Path(tempfile.gettempdir()) / "hyt-bench-validate" / str(args.episodes)
    out = cache / "out"
    if not (out / "meta" / "manifest.json").exists():
        per = max(args.episodes // 6, 1)
        kinematic.write_dataset(cache / "in", {g: {2: per, 3: per} for g in ("place-next-to", "place-on-top", "stack-tower")},
                                seed=0, video_size=256)
        from typer.testing import CliRunner

        from cli import app

        res = CliRunner().invoke(app, ["clevrskills", "--input", str(cache / "in"), "--out", str(out), "--workers", "2", "--quiet"])
        assert res.exit_code == 0, res.output
    assert validate_dataset(out) == [], "the benchmark dataset should be valid"

    import pyarrow.parquet as pq

    manifest = json.loads((out / "meta" / "manifest.json").read_text())
    info = json.loads((out / "meta" / "info.json").read_text())
    stats = json.loads((out / "meta" / "stats.json").read_text())
    files = data_files(out)
    mb = sum(p.stat().st_size for p in dataset_files(out)) / 1e6
    frames = info["total_frames"]
    shape = {"observation.images.base": info["features"]["observation.images.base"]["shape"]}

    def read_all() -> None:
        for p in files:
            p.read_bytes()

    def images() -> None:
        for p in files:
            pf = pq.ParquetFile(p)
            for rg in range(pf.num_row_groups):
                check_images(pf.read_row_group(rg, columns=list(shape)), str(p), shape, _Problems())

    episodes = _read_episodes_meta(out, _Problems())
    floor = timed(read_all, 3)
    rows = [
        ("read every file once (floor)", floor),
        ("SHA-256 of every file", timed(lambda: check_file_digests(out, manifest, _Problems()), 3)),
        ("decode every JPEG", timed(images)),
        ("recompute stats", timed(lambda: check_stats(out, files, stats, episodes, _Problems()))),
        ("whole validate_dataset", timed(lambda: validate_dataset(out))),
    ]
    print(f"\n{args.episodes} episodes, {frames} frames, {len(files)} data files, {mb:.1f} MB (224 px JPEG)")
    print(f"{'step':32} {'seconds':>8} {'MB/s':>8} {'frames/s':>10} {'x floor':>8}")
    for name, s in rows:
        print(f"{name:32} {s:8.3f} {mb / s:8.1f} {frames / s:10.0f} {s / floor:8.1f}")

    opened = timed(lambda: open_for_reading(out), 5)
    reader = timed(lambda: ShardReader(out, images=True), 5)
    print(f"\n{'reader open':32} {'seconds':>8}")
    print(f"{'open_for_reading (the check)':32} {opened:8.4f}")
    print(f"{'ShardReader (check + footers)':32} {reader:8.4f}  check = {opened / reader:.0%} of it")


if __name__ == "__main__":
    main()
