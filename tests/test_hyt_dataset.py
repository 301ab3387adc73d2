"""HyTDataset over real shards: formats per modality, determinism across workers, errors, encoding."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest
import torch
from hyt_fixtures import *  # noqa: F403
from hyt_fixtures import null_thoughts, rewrite_shards
from torch.utils.data import DataLoader

from annotate.hyt import HyTCollator, HyTDataset
from annotate.hyt.collate import plain_batch
from annotate.hyt.encode import IGNORE_INDEX
from annotate.hyt.modality import MODALITIES
from annotate.hyt.shards import DatasetError


@pytest.fixture(scope="module")
def FRAMES(cs_dataset: Path) -> int:  # noqa: N802 - reads like the constant it replaces
    """Frames of the bundled samples as annotated (the samples are regenerated over time)."""
    return json.loads((cs_dataset / "meta" / "info.json").read_text())["total_frames"]


def key(sample: dict[str, Any]) -> tuple:
    return (sample["modality"], sample["prompt"], sample["target"], tuple(sample["action_bins"]))


def stream(ds: HyTDataset, workers: int) -> list[dict[str, Any]]:
    loader = DataLoader(ds, batch_size=None, num_workers=workers, collate_fn=plain_batch)
    return list(loader)


def test_plain_samples_follow_the_formats_of_each_modality(cs_dataset: Path, FRAMES: int) -> None:
    ds = HyTDataset(cs_dataset, processor=None, seed=0)
    samples = list(ds)
    assert len(samples) == FRAMES and sorted(s["index"] for s in samples) == list(range(FRAMES))
    seen = Counter(s["modality"] for s in samples)
    assert set(seen) == set(MODALITIES)
    for s in samples:
        thought = s["thought"]
        assert s["image"] is not None and s["image"].size == (224, 224)
        assert len(s["action"]) == 7 and len(s["action_bins"]) == 7
        assert s["prompt"].endswith({"act": " <act>", "think": " <think>", "follow": " <follow>"}[s["modality"]])
        if s["modality"] == "follow":
            assert s["prompt"].startswith(thought) and "What should the robot do" not in s["prompt"]
            assert s["target"] == ""
        else:
            assert s["prompt"].startswith("What should the robot do to ")
            assert s["target"] == (thought if s["modality"] == "think" else "")
        assert ("gripper on" in s["prompt"]) or ("gripper off" in s["prompt"])


def test_same_sample_for_any_number_of_workers(cs_no_images: Path, FRAMES: int) -> None:
    ds = HyTDataset(cs_no_images, processor=None, seed=5, images=False, shuffle_buffer=64)
    ds.set_epoch(2)
    by_workers = {}
    for workers in (0, 1, 2):
        samples = stream(ds, workers)
        indices = [s["index"] for s in samples]
        assert sorted(indices) == list(range(FRAMES)), f"{workers} workers: not every frame exactly once"
        by_workers[workers] = {s["index"]: key(s) for s in samples}
    assert by_workers[0] == by_workers[1] == by_workers[2]
    # And the direct read of a frame gives the streamed sample.
    for index in (0, 77, 382):
        assert key(ds.sample(index)) == by_workers[0][index]


def test_seed_and_epoch_determine_order_and_modalities(cs_no_images: Path, FRAMES: int) -> None:
    def run(seed: int, epoch: int) -> list[tuple]:
        ds = HyTDataset(cs_no_images, processor=None, seed=seed, images=False)
        ds.set_epoch(epoch)
        return [(s["index"], s["modality"]) for s in ds]

    a = run(0, 0)
    assert a == run(0, 0)
    assert [i for i, _ in a] != [i for i, _ in run(0, 1)]
    assert dict(a) != dict(run(0, 1)) and dict(a) != dict(run(1, 0))
    in_order = [s["index"] for s in HyTDataset(cs_no_images, images=False, shuffle=False)]
    assert in_order == list(range(FRAMES))


def test_modality_frequencies_over_epochs_match_the_weights(cs_no_images: Path, FRAMES: int) -> None:
    ds = HyTDataset(cs_no_images, processor=None, seed=0, images=False, weights={"act": 0.2, "think": 0.3, "follow": 0.5})
    counts: Counter[str] = Counter()
    for epoch in range(12):
        ds.set_epoch(epoch)
        counts.update(s["modality"] for s in ds)
    total = sum(counts.values())
    assert total == 12 * FRAMES
    # sigma at p = 0.5 over 4596 draws is 0.0074; 0.03 is 4 sigma.
    assert {m: counts[m] / total for m in MODALITIES} == pytest.approx({"act": 0.2, "think": 0.3, "follow": 0.5}, abs=0.03)


def test_frames_without_thoughts_are_act_only(cs_dataset: Path, tmp_path: Path) -> None:
    partial = rewrite_shards(cs_dataset, tmp_path / "partial", lambda t, ep: null_thoughts(t, lambda f: f % 2 == 0))
    ds = HyTDataset(partial, processor=None, seed=0, images=False)
    assert 0.4 < ds.thought_fraction < 0.6
    samples = list(ds)
    without = [s for s in samples if s["thought"] is None]
    assert without and all(s["modality"] == "act" for s in without)
    assert all(s["frame_index"] % 2 == 1 for s in without)
    with_thought = Counter(s["modality"] for s in samples if s["thought"] is not None)
    assert set(with_thought) == set(MODALITIES)


def test_a_dataset_without_any_thought_is_refused_with_what_to_do(cs_dataset: Path, tmp_path: Path, FRAMES: int) -> None:
    none = rewrite_shards(cs_dataset, tmp_path / "none", lambda t, ep: null_thoughts(t, lambda f: False))
    with pytest.raises(DatasetError, match=r"no frame has a thought.*weights=\{'act': 1.0\}"):
        HyTDataset(none, processor=None, images=False)
    act_only = list(HyTDataset(none, processor=None, images=False, weights={"act": 1.0}))
    assert len(act_only) == FRAMES and {s["modality"] for s in act_only} == {"act"}

    def drop(t: pa.Table, ep: int) -> pa.Table:
        return t.drop_columns(["thought"])

    no_column = rewrite_shards(cs_dataset, tmp_path / "no_column", drop)
    with pytest.raises(DatasetError, match="has no 'thought' column"):
        HyTDataset(no_column, processor=None, images=False)


def test_sources_without_gripper_text_get_prompts_without_it(cs_dataset: Path, tmp_path: Path, FRAMES: int) -> None:
    libero_like = rewrite_shards(cs_dataset, tmp_path / "nogrip", lambda t, ep: t.drop_columns(["gripper_text"]))
    samples = list(HyTDataset(libero_like, processor=None, images=False, seed=1))
    assert len(samples) == FRAMES
    for s in samples:
        assert "gripper" not in s["prompt"] and "suction" not in s["prompt"]
        if s["modality"] == "follow":
            assert s["prompt"] == f"{s['thought']} <follow>"
        else:
            assert s["prompt"].endswith("? <act>") or s["prompt"].endswith("? <think>")


def test_shards_without_footer_statistics_are_located_by_reading(cs_dataset: Path, tmp_path: Path) -> None:
    bare = rewrite_shards(cs_dataset, tmp_path / "bare", lambda t, ep: t, write_statistics=False)
    a = HyTDataset(bare, processor=None, images=False, seed=2)
    b = HyTDataset(cs_dataset, processor=None, images=False, seed=2)
    assert a.reader.episodes[0].num_frames == b.reader.episodes[0].num_frames
    assert [(e.episode_index, e.start, e.num_frames, e.num_thoughts) for e in a.reader.episodes] == \
        [(e.episode_index, e.start, e.num_frames, e.num_thoughts) for e in b.reader.episodes]
    assert [key(s) for s in a] == [key(s) for s in b]


def test_bad_inputs_name_the_problem_and_the_fix(cs_no_images: Path, tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match=r"annotate clevrskills --out"):
        HyTDataset(tmp_path, processor=None)
    with pytest.raises(DatasetError, match=r"images=False.*--images jpeg"):
        HyTDataset(cs_no_images, processor=None)
    with pytest.raises(ValueError, match="sum to"):
        HyTDataset(cs_no_images, processor=None, images=False, weights={"act": 0.5})
    with pytest.raises(TypeError, match="PaliGemma-style processor"):
        HyTDataset(cs_no_images, processor=object(), images=False)


def test_encoded_samples_mask_exactly_the_targets(cs_dataset: Path, tiny_proc, FRAMES: int) -> None:
    ds = HyTDataset(cs_dataset, processor=tiny_proc, seed=0)
    plain = HyTDataset(cs_dataset, processor=None, seed=0)
    tok = tiny_proc.tokenizer
    n_image = tiny_proc.image_seq_length
    seen = set()
    for index in range(0, FRAMES, 7):
        enc, ref = ds.sample(index), plain.sample(index)
        ids, labels, types = enc["input_ids"], enc["labels"], enc["token_type_ids"]
        assert MODALITIES[enc["modality"]] == ref["modality"] and enc["index"] == index
        seen.add(ref["modality"])
        target = labels != IGNORE_INDEX
        assert torch.equal(target, types == 1)
        first = int(target.nonzero()[0])
        assert bool(target[first:].all()) and not bool(target[:first].any())  # one contiguous suffix
        assert torch.equal(labels[target], ids[target])
        prefix = ids[:first].tolist()
        assert prefix[:n_image] == [tiny_proc.image_token_id] * n_image and prefix[n_image] == tok.bos_token_id
        assert tok.decode(prefix[n_image + 1 :]) == ref["prompt"] + "\n"
        suffix = ids[first:].tolist()
        assert suffix[-1] == tok.eos_token_id
        actions = suffix[-8:-1]
        assert ds.vocabulary.bins(np.array(actions)).tolist() == ref["action_bins"]
        assert tok.decode(suffix[:-8]) == ref["target"]
        assert enc["pixel_values"].shape == (3, 32, 32) and enc["pixel_values"].dtype == torch.float32
    assert seen == set(MODALITIES)


def test_text_only_prefix_is_the_image_prefix_without_image_tokens(cs_dataset: Path, tiny_proc) -> None:
    with_img = HyTDataset(cs_dataset, processor=tiny_proc, seed=0)
    without = HyTDataset(cs_dataset, processor=tiny_proc, seed=0, images=False)
    a, b = with_img.sample(100), without.sample(100)
    image_id = tiny_proc.image_token_id
    assert a["input_ids"][a["input_ids"] != image_id].tolist() == b["input_ids"].tolist()
    assert "pixel_values" not in b


def test_added_action_tokens_mode(cs_dataset: Path, tiny_proc) -> None:
    before = len(tiny_proc.tokenizer)
    ds = HyTDataset(cs_dataset, processor=tiny_proc, seed=0, action_tokens="added", images=False)
    assert len(tiny_proc.tokenizer) == before + 256
    enc = ds.sample(10)
    actions = enc["input_ids"][-8:-1]
    assert bool((actions >= before).all())
    assert tiny_proc.tokenizer.convert_ids_to_tokens(actions.tolist())[0].startswith("<action_")


def test_collate_pads_right_and_keeps_pads_out_of_the_loss(cs_dataset: Path, tiny_proc) -> None:
    ds = HyTDataset(cs_dataset, processor=tiny_proc, seed=0, shuffle_buffer=128)
    collate = HyTCollator(tiny_proc.tokenizer.pad_token_id, pad_to_multiple_of=8)
    loader = DataLoader(ds, batch_size=6, num_workers=2, collate_fn=collate)
    batch = next(iter(loader))
    b, length = batch["input_ids"].shape
    assert b == 6 and length % 8 == 0
    lengths = batch["attention_mask"].sum(1)
    assert int(lengths.max()) <= length
    for i in range(b):
        n = int(lengths[i])
        assert bool(batch["attention_mask"][i, :n].all()) and not bool(batch["attention_mask"][i, n:].any())
        assert bool((batch["labels"][i, n:] == IGNORE_INDEX).all())
        assert bool((batch["input_ids"][i, n:] == tiny_proc.tokenizer.pad_token_id).all())
        assert int(batch["input_ids"][i, n - 1]) == tiny_proc.tokenizer.eos_token_id
    assert batch["pixel_values"].shape == (6, 3, 32, 32)
    assert batch["modality"].shape == (6,) and batch["index"].shape == (6,)
    with pytest.raises(TypeError, match="tokenized samples"):
        collate([{"modality": "act"}])


def test_action_ids_that_collide_with_text_tokens_are_refused(cs_dataset: Path, tiny_proc) -> None:
    # A 'vocabulary' of 300 puts the bins on ids 44..299: ordinary BPE tokens of this tokenizer.
    ds = HyTDataset(cs_dataset, processor=tiny_proc, images=False, vocab_size=300)
    with pytest.raises(ValueError, match=r"tokenizes into action token ids.*action_tokens='added'"):
        ds.sample(0)


def test_fast_prefix_path_equals_the_processor_call(cs_dataset: Path, tiny_proc) -> None:
    ds = HyTDataset(cs_dataset, processor=tiny_proc, seed=0)
    plain = HyTDataset(cs_dataset, processor=None, seed=0)
    enc = ds.encoder
    first = plain.sample(0)
    enc.prefix(first["prompt"], first["image"])
    assert enc._layout_checked is True  # PaliGemma's layout was reproduced, the fast path is on
    for index in (5, 150, 382):
        s = plain.sample(index)
        fast, slow = enc.prefix(s["prompt"], s["image"]), enc._processor_prefix(s["prompt"], s["image"])
        assert np.array_equal(fast.input_ids, slow.input_ids)
        assert np.array_equal(fast.pixel_values, slow.pixel_values)
