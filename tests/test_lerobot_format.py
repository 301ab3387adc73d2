"""What LeRobot needs of our meta files, checked without LeRobot (test_lerobot_compat.py runs
the real one): stats for every numeric feature and camera in LeRobot's shapes, per-episode stats,
info.json values of LeRobot's types, no nulls anywhere."""

from __future__ import annotations

import io
import json

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
from PIL import Image

from annotate.shards.dataset import data_files
from annotate.shards.stats import ImageStats, image_episode_stats, image_histogram, image_sample_indices, image_values
from tests.conftest import invoke


def _jpeg(rgb: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG")  # lossless: the expected values are exact
    return buf.getvalue()


def test_image_stats_are_exact_per_channel_in_unit_range():
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (8, 6, 3), dtype=np.uint8) for _ in range(5)]
    st = image_episode_stats([_jpeg(f) for f in frames]).to_json()
    px = np.concatenate([f.reshape(-1, 3) for f in frames]).T / 255.0
    assert np.array(st["mean"]).shape == (3, 1, 1) and st["count"] == [5]
    np.testing.assert_allclose(np.array(st["mean"]).ravel(), px.mean(axis=1))
    np.testing.assert_allclose(np.array(st["std"]).ravel(), px.std(axis=1))
    np.testing.assert_allclose(np.array(st["q50"]).ravel(), np.quantile(px, 0.5, axis=1, method="inverted_cdf"))
    assert 0.0 <= np.min(st["min"]) and np.max(st["max"]) <= 1.0
    merged = ImageStats()
    merged.merge(image_episode_stats([_jpeg(f) for f in frames[:2]]))
    merged.merge(image_episode_stats([_jpeg(f) for f in frames[2:]]))
    assert merged.to_json() == st


def test_image_histogram_counts_the_decoded_pixels():
    rng = np.random.default_rng(1)
    for shape in [(8, 6, 3), (64, 48, 3), (400, 320, 3)]:  # the last one downsampled
        jpeg = _jpeg(rng.integers(0, 256, shape, dtype=np.uint8))
        pixels = image_values(jpeg)
        counted = np.stack([np.bincount(pixels[c], minlength=256) for c in range(3)])
        np.testing.assert_array_equal(image_histogram(jpeg), counted)
        by_pixels = ImageStats()
        by_pixels.add(pixels)
        assert by_pixels.hist.tolist() == counted.tolist()


def test_image_sample_follows_lerobot_sizes():
    assert len(image_sample_indices(50)) == 50
    assert len(image_sample_indices(1000)) == 177  # 1000 ** 0.75
    assert len(image_sample_indices(150)) == 100
    assert image_values(_jpeg(np.zeros((400, 320, 3), np.uint8))).shape == (3, 200 * 160)  # downsampled


def test_meta_files_have_lerobot_types_and_every_stat(clevr_input, tmp_path, runner):
    out = tmp_path / "out"
    res = invoke(runner, "clevrskills", "--input", clevr_input, "--out", out, "--workers", "1", "--quiet")
    assert res.exit_code == 0, res.output
    info = json.loads((out / "meta/info.json").read_text())
    assert info["fps"] == 20 and isinstance(info["fps"], int) and isinstance(info["data_files_size_in_mb"], int)
    stats = json.loads((out / "meta/stats.json").read_text())
    episodes = pd.read_parquet(out / "meta/episodes/chunk-000/file-000.parquet")
    for name, ft in info["features"].items():
        assert ft["dtype"] in ("float32", "float64", "int64", "bool", "string", "image"), (name, ft)
        if ft["dtype"] == "string":
            assert name not in stats
            continue
        shape = [3, 1, 1] if ft["dtype"] == "image" else ft["shape"]
        for key in ("min", "max", "mean", "std", "q01", "q10", "q50", "q90", "q99"):
            assert list(np.array(stats[name][key]).shape) == shape, (name, key)
            assert np.array(episodes[f"stats/{name}/{key}"].iloc[0].tolist()).size == int(np.prod(shape)), (name, key)
    assert stats["moving"]["max"] == [1.0] and stats["index"]["max"] == [info["total_frames"] - 1]
    table = pq.read_table(data_files(out)[0])
    assert [c for c in table.column_names if table.column(c).null_count] == []
