"""Throughput of the HyT data path: samples/s with and without images, plain and tokenized.

    PYTHONPATH=$PWD python benchmarks/bench_hyt.py                  # the bundled samples (383 frames)
    PYTHONPATH=$PWD python benchmarks/bench_hyt.py --episodes 60    # 60 kinematic demos instead
    PYTHONPATH=$PWD python benchmarks/bench_hyt.py --dataset runs/cs3000 --workers 0 2

Each path streams whole epochs of HyTDataset (reading the Parquet row groups, drawing modalities,
binning actions, formatting, and for the tokenized paths running the PaliGemma processor with a
224 px SigLIP image processor, 256 image tokens, as PaliGemma-2 224) until --seconds have passed.
The tokenizer is the tiny offline BPE (a real Gemma tokenizer is a larger vocabulary, similar
per-call cost). The batched rows add HyTCollator through a DataLoader with persistent workers.
Ratios are against the plain text-only path. Samples per CPU-second (this process) is printed
beside wall-clock samples/s because it is far less sensitive to other jobs on a shared machine;
the load average is printed with the table.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import DataLoader


def make_dataset(work: Path, episodes: int) -> Path:
    from typer.testing import CliRunner

    from cli import app

    args = ["clevrskills", "--out", str(work / "ds"), "--quiet", "--workers", "1"]
    if episodes:
        from annotate.synth.clevrskills_kinematic import write_dataset

        groups = ("place-next-to", "place-on-top", "stack-tower")
        per = {g: {3: episodes // 3 + (1 if i < episodes % 3 else 0)} for i, g in enumerate(groups)}
        write_dataset(work / "src", per, seed=0, video_size=256)
        args += ["--input", str(work / "src")]
    result = CliRunner().invoke(app, args)
    if result.exit_code != 0:
        raise SystemExit(result.output)
    return work / "ds"


def rate(make_iter: Any, seconds: float, per_item: Any = 1) -> tuple[int, float, float]:
    """Samples, wall time and this process's CPU time over whole epochs until `seconds` have passed.

    CPU time is the steadier figure on a shared machine (other jobs stretch wall time, not it);
    with DataLoader workers the work happens in other processes, so only wall time counts there."""
    n, start, cpu_start, epoch = 0, time.perf_counter(), time.process_time(), 0
    while True:
        for item in make_iter(epoch):
            n += per_item(item) if callable(per_item) else per_item
        epoch += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return n, elapsed, time.process_time() - cpu_start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dataset", type=Path, help="an existing annotated dataset (default: make one)")
    parser.add_argument("--episodes", type=int, default=0, help="make a dataset of N kinematic demos (0: the bundled samples)")
    parser.add_argument("--seconds", type=float, default=3.0, help="minimum time per path")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--workers", type=int, nargs="*", default=[0, 2], help="DataLoader workers for the batched rows")
    parser.add_argument("--threads", type=int, default=1, help="torch threads in the main process")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from annotate.hyt import HyTCollator, HyTDataset
    from annotate.hyt.tiny import dataset_texts, tiny_processor

    with tempfile.TemporaryDirectory() as tmp:
        root = args.dataset or make_dataset(Path(tmp), args.episodes)
        processor = tiny_processor(dataset_texts(root), image_size=224, patch_size=14)
        collate = HyTCollator(processor.tokenizer.pad_token_id)

        def stream(proc: Any, images: bool) -> Any:
            def make(epoch: int) -> Any:
                ds = HyTDataset(root, processor=proc, images=images, seed=0, epoch=epoch)
                return iter(ds)
            return make

        def batched(workers: int) -> Any:
            # One loader for all epochs, persistent workers: their start-up is paid once, as in training.
            ds = HyTDataset(root, processor=processor, images=True, seed=0)
            loader = DataLoader(ds, batch_size=args.batch_size, num_workers=workers, collate_fn=collate,
                                persistent_workers=workers > 0)

            def make(epoch: int) -> Any:
                return iter(loader)
            return make

        probe = HyTDataset(root, processor=None, images=False)
        rows: list[tuple[str, int, float, float | None]] = []
        for name, make, per, in_process in [
            ("plain, no images", stream(None, False), 1, True),
            ("plain, images (JPEG decode)", stream(None, True), 1, True),
            ("tokenized, no images", stream(processor, False), 1, True),
            ("tokenized, images (224 px)", stream(processor, True), 1, True),
            *[(f"batched {args.batch_size}, images, {w} workers", batched(w), lambda b: len(b["index"]), w == 0)
              for w in args.workers],
        ]:
            n, elapsed, cpu = rate(make, args.seconds, per)
            rows.append((name, n, elapsed, cpu if in_process else None))

        load = os.getloadavg()
        print(f"\nHyT data path on {root} ({probe.num_frames} frames, {probe.num_episodes} episodes), "
              f"torch threads {args.threads}, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}, "
              f"{os.cpu_count()} CPUs\n")
        base_wall = rows[0][1] / rows[0][2]
        base_cpu = rows[0][1] / rows[0][3]
        print(f"| {'path':<34} | {'samples':>8} | {'wall s':>7} | {'samples/s':>9} | {'ratio':>6} "
              f"| {'samples/CPU-s':>13} | {'ratio':>6} |")
        print(f"|{'-' * 36}|{'-' * 10}|{'-' * 9}|{'-' * 11}|{'-' * 8}|{'-' * 15}|{'-' * 8}|")
        for name, n, elapsed, cpu in rows:
            r = n / elapsed
            per_cpu = f"{n / cpu:>13.1f} | {n / cpu / base_cpu:>6.3f}" if cpu else f"{'n/a':>13} | {'':>6}"
            print(f"| {name:<34} | {n:>8} | {elapsed:>7.2f} | {r:>9.1f} | {r / base_wall:>6.3f} | {per_cpu} |")


if __name__ == "__main__":
    main()
