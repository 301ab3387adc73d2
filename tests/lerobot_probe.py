"""Runs inside .venv-lerobot (the real lerobot 0.6.1, Python 3.12): puts one of our datasets
through LeRobot's own loader, collate, action chunks, training and viewer, and prints one JSON
object with the outcome of each operation. tests/test_lerobot_compat.py asserts on it.

Usage: python lerobot_probe.py DATASET_ROOT WORK_DIR
Each operation is tried on its own, so one failure does not hide the others.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import traceback
from pathlib import Path

CHUNK = 10


def _try(results: dict, name: str, fn) -> None:
    start = time.perf_counter()
    try:
        results[name] = {"ok": True, **(fn() or {})}
    except Exception as exc:  # reported, not raised: the test names the failing operation
        results[name] = {"ok": False, "error": f"{type(exc).__name__}: {exc}",
                         "traceback": traceback.format_exc(limit=8)[-3000:]}
    results[name]["seconds"] = round(time.perf_counter() - start, 1)
    print(f"[probe] {name}: {'ok' if results[name]['ok'] else 'FAILED'} in {results[name]['seconds']} s", file=sys.stderr)


def _nones(item: dict) -> list[str]:
    return [k for k, v in item.items() if v is None]


def main() -> None:
    root, work = Path(sys.argv[1]), Path(sys.argv[2])
    work.mkdir(parents=True, exist_ok=True)
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    results: dict = {}
    state: dict = {}

    def open_dataset():
        ds = LeRobotDataset("local/hyt", root=root)
        state["ds"] = ds
        return {"frames": len(ds), "episodes": ds.meta.total_episodes, "fps": ds.fps}

    def index_all():
        ds = state["ds"]
        bad = {}
        for i in range(len(ds)):
            n = _nones(ds[i])
            if n:
                bad[i] = n
        if bad:
            raise ValueError(f"{len(bad)} frames hold None: {dict(list(bad.items())[:3])}")
        item = ds[0]
        return {"dtypes": {k: str(v.dtype) for k, v in item.items() if isinstance(v, torch.Tensor)}}

    def collate():
        loader = torch.utils.data.DataLoader(state["ds"], batch_size=8, shuffle=False, num_workers=0)
        batch = next(iter(loader))
        return {"keys": sorted(batch), "action_shape": list(batch["action"].shape)}

    def action_chunk():
        fps = state["ds"].fps
        ds = LeRobotDataset("local/hyt", root=root, delta_timestamps={"action": [k / fps for k in range(CHUNK)]})
        failed = []
        for i in range(len(ds)):
            try:
                item = ds[i]
                assert tuple(item["action"].shape[:1]) == (CHUNK,), item["action"].shape
            except Exception as exc:
                failed.append((i, f"{type(exc).__name__}: {exc}"))
        if failed:
            raise ValueError(f"{len(failed)} of {len(ds)} frames fail: {failed[:3]}")
        return {"frames": len(ds)}

    def train():
        out = work / "train"
        bindir = Path(sys.executable).parent
        cmd = [str(bindir / "lerobot-train"), "--dataset.repo_id=local/hyt", f"--dataset.root={root}",
               "--policy.type=act", "--policy.device=cpu", "--policy.push_to_hub=false", "--steps=2",
               # ACT's one default that needs the network (ImageNet ResNet-18 weights from
               # download.pytorch.org); everything else, use_imagenet_stats included, is default.
               "--policy.pretrained_backbone_weights=null",
               "--batch_size=2", "--num_workers=0", "--save_checkpoint=false", "--wandb.enable=false",
               "--log_freq=1", f"--output_dir={out}"]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env={**os.environ, "HF_HUB_OFFLINE": "1"})
        if p.returncode != 0:
            raise RuntimeError(f"lerobot-train exited {p.returncode}: {(p.stdout + p.stderr)[-2500:]}")
        return {"returncode": p.returncode}

    def viz():
        out = work / "viz"
        bindir = Path(sys.executable).parent
        cmd = [str(bindir / "lerobot-dataset-viz"), "--repo-id=local/hyt", f"--root={root}", "--episode-index=0",
               "--save=1", f"--output-dir={out}", "--num-workers=0"]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env={**os.environ, "HF_HUB_OFFLINE": "1"})
        rrds = sorted(str(x) for x in out.glob("*.rrd")) if out.exists() else []
        if p.returncode != 0 or not rrds:
            raise RuntimeError(f"lerobot-dataset-viz exited {p.returncode}, .rrd files {rrds}: {(p.stdout + p.stderr)[-2500:]}")
        return {"rrd": rrds, "rrd_bytes": os.path.getsize(rrds[0])}

    _try(results, "open", open_dataset)
    if results["open"]["ok"]:
        _try(results, "index", index_all)
        _try(results, "collate", collate)
        _try(results, "action_chunk", action_chunk)
    _try(results, "train", train)
    _try(results, "viz", viz)
    print(json.dumps(results))


if __name__ == "__main__":
    main()
