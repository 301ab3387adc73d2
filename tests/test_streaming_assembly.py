"""The in-order writer: shards written while the map runs, the same bytes as writing them after it."""

from __future__ import annotations

import json
import shutil

import numpy as np

from annotate.pipeline import _InOrder
from annotate.shards import dataset
from annotate.shards.dataset import Staging
from annotate.shards.stats import RunningStats
from conftest import invoke


def test_binning_once_the_range_is_known_gives_the_same_statistics():
    """The old writer binned each episode with the range found by a first pass; the new one keeps
    the moments, takes the range from them and bins in batches: the same floats, the same JSON."""
    rng = np.random.default_rng(3)
    episodes = [rng.normal(size=(int(n), 7)) * rng.uniform(0.1, 50) for n in rng.integers(1, 90, size=40)]
    episodes[5][3, 2] = np.float64(np.float32(1e-30))  # a tiny value near another, odd magnitudes
    lo = np.min([e.min(axis=0) for e in episodes], axis=0)
    hi = np.max([e.max(axis=0) for e in episodes], axis=0)
    two_pass = RunningStats(lo, hi)
    for e in episodes:
        two_pass.add(e)
    moments = RunningStats(dims=7)
    for e in episodes:
        moments.add(e)
    streamed = moments.bounded(moments.vmin, moments.vmax)
    streamed.bin(np.concatenate(episodes[:17]))
    streamed.bin(np.concatenate(episodes[17:]))
    assert np.array_equal(streamed.hist, two_pass.hist) and streamed.hist.sum() == sum(len(e) for e in episodes) * 7
    assert json.dumps(streamed.to_json((7,))) == json.dumps(two_pass.to_json((7,)))


class _Recorder:
    def __init__(self) -> None:
        self.added: list[str] = []

    def add(self, key: str) -> None:
        self.added.append(key)


def test_episodes_reach_the_writer_in_run_order_whatever_order_they_finish_in():
    rec = _Recorder()
    keys = ["a", "b", "c", "d", "e"]
    sidecars: dict[str, dict] = {}
    writer = _InOrder(rec, keys, sidecars)  # type: ignore[arg-type]
    for key, status in [("c", "ok"), ("e", "ok"), ("a", "ok"), ("b", "rejected"), ("d", "ok")]:
        sidecars[key] = {"status": status}
        writer.feed()
        if key == "c" or key == "e":
            assert rec.added == []  # "a" is not staged yet: nothing may be written
        if key == "a":
            assert rec.added == ["a"]
        if key == "b":
            assert rec.added == ["a", "c"]  # the rejected one is skipped, the staged "c" follows
    assert rec.added == ["a", "c", "d", "e"]
    writer.feed()
    assert rec.added == ["a", "c", "d", "e"]  # each key once


def test_the_shards_are_written_while_episodes_are_still_being_annotated(clevr_input, tmp_path, runner, monkeypatch):
    """With one worker the writer appends each episode a chunk after it is staged, not at the end;
    the result equals the one-shot `assemble` of the same staged episodes, byte for byte."""
    staged_when_written: list[int] = []
    seen: dict = {}
    original_init, original_add, original_finish = dataset.Assembler.__init__, dataset.Assembler.add, dataset.Assembler.finish

    def init(self, out, staging, spec, episode_fields, **kw):  # type: ignore[no-untyped-def]
        seen.update(spec=spec, episode_fields=episode_fields)
        original_init(self, out, staging, spec, episode_fields, **kw)

    def add(self, key):  # type: ignore[no-untyped-def]
        staged_when_written.append(len(list((self.staging.store.local_root / self.staging.dir).glob("*.json"))))
        seen.setdefault("keys", []).append(key)
        return original_add(self, key)

    def finish(self, manifest):  # type: ignore[no-untyped-def]
        seen["manifest"] = manifest
        shutil.copytree(self.staging.store.local_root / dataset.STAGING, tmp_path / "again" / ".staging")  # kept for the one-shot writer
        return original_finish(self, manifest)

    monkeypatch.setattr(dataset.Assembler, "__init__", init)
    monkeypatch.setattr(dataset.Assembler, "add", add)
    monkeypatch.setattr(dataset.Assembler, "finish", finish)
    out = tmp_path / "out"
    res = invoke(runner, "clevrskills", "--input", clevr_input, "--out", out, "--workers", "1", "--image-size", "32",
                 "--file-mb", "0.01", "--quiet")
    assert res.exit_code == 0, res.output
    assert len(staged_when_written) == 6
    assert staged_when_written[0] < 6  # the first episode was written before the last one was staged

    monkeypatch.undo()
    again = tmp_path / "again"
    dataset.assemble(again, Staging(again), seen["keys"], seen["spec"], seen["manifest"], seen["episode_fields"])
    files = sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file() and ".staging" not in p.parts)
    assert len([f for f in files if f.parts[0] == "data"]) > 1  # several data files: roll-over included
    for rel in files:
        assert (out / rel).read_bytes() == (again / rel).read_bytes(), f"{rel} differs"
