"""A real training step on a tiny random PaliGemma-2, and inference in the three modes."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from hyt_fixtures import *  # noqa: F403
from torch.utils.data import DataLoader

from annotate.hyt import HyTCollator, HyTDataset, HyTPolicy, training_step
from annotate.hyt.tiny import tiny_paligemma
from annotate.hyt.train import ensure_vocabulary


@pytest.fixture(autouse=True)
def one_thread() -> Iterator[None]:
    """The CI box has 2 shared cores: torch's 2-thread kernels spin against each other there
    (measured 15x slower under load), one thread is steady."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_training_on_the_bundled_samples_decreases_the_loss(cs_dataset: Path, tiny_proc) -> None:
    ds = HyTDataset(cs_dataset, processor=tiny_proc, seed=0, shuffle_buffer=256)
    model = tiny_paligemma(tiny_proc)
    loader = DataLoader(ds, batch_size=8, num_workers=0, collate_fn=HyTCollator(tiny_proc.tokenizer.pad_token_id))
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses, modalities = [], set()
    for step, batch in enumerate(loader):
        result = training_step(model, batch, optimizer)
        losses.append(result.loss)
        modalities.update(result.loss_by_modality)
        assert result.target_tokens >= 8 * 8  # at least 7 action tokens + <eos> per sample
        if step == 11:
            break
    assert len(losses) == 12 and all(np.isfinite(losses))
    assert np.mean(losses[-3:]) < np.mean(losses[:3]) - 0.5, losses
    assert modalities == {"act", "think", "follow"}


def test_overfit_frames_come_back_in_act_think_and_follow_mode(cs_dataset: Path, tiny_proc) -> None:
    """Two frames, each in all three modalities, memorised: each mode must then give back that
    frame's own action bins (and thought), which only works if training and inference agree on
    the formats, the masks, the action ids and the decoding."""
    modes = ("act", "think", "follow")
    by_mode = {m: HyTDataset(cs_dataset, processor=tiny_proc, weights={m: 1.0}, seed=0) for m in modes}
    plain = HyTDataset(cs_dataset, processor=None, seed=0)
    frames = [40, 300]
    batch = HyTCollator(tiny_proc.tokenizer.pad_token_id)([by_mode[m].sample(i) for i in frames for m in modes])
    model = tiny_paligemma(tiny_proc)
    optimizer = torch.optim.Adam(model.parameters(), lr=5e-3)
    loss = float("inf")
    for _ in range(250):
        loss = training_step(model, batch, optimizer).loss
        if loss < 0.005:
            break
    assert loss < 0.005, f"did not memorise two frames in 250 steps (loss {loss})"

    policy = HyTPolicy.from_dataset(model, by_mode["act"])
    for index in frames:
        ref = plain.sample(index)
        loc, row = plain.reader.locate_index(index)
        frame = plain.reader.read(loc)
        task, gripper = frame.task_prompt[row], frame.gripper_text[row]
        act = policy.act(ref["image"], task, gripper)
        think = policy.think(ref["image"], task, gripper)
        follow = policy.follow(ref["image"], ref["thought"], gripper)
        for pred in (act, think, follow):
            assert pred.bins.tolist() == ref["action_bins"], (index, pred.modality)
            assert np.allclose(pred.actions, plain.action_tokenizer.decode(np.array(ref["action_bins"])))
        assert think.thought == ref["thought"]
        assert len(act.generated_ids) == 8 and act.generated_ids[-1] == tiny_proc.tokenizer.eos_token_id


def test_untrained_model_still_decodes_valid_actions_within_the_thought_budget(cs_dataset: Path, tiny_proc) -> None:
    ds = HyTDataset(cs_dataset, processor=tiny_proc, seed=0)
    policy = HyTPolicy.from_dataset(tiny_paligemma(tiny_proc, seed=3), ds, max_thought_tokens=5)
    ref = HyTDataset(cs_dataset, processor=None, seed=0).sample(7)
    for pred in (policy.think(ref["image"], "What should the robot do to stack the cubes?"),
                 policy.act(ref["image"], "What should the robot do to stack the cubes?", "gripper off"),
                 policy.follow(ref["image"], "move to the red cube, move: left")):
        assert pred.bins.shape == (7,) and np.all((pred.bins >= 0) & (pred.bins < 256))
        assert np.all((pred.actions >= ds.action_tokenizer.low - 1e-6) & (pred.actions <= ds.action_tokenizer.high + 1e-6))
        action_count = int(ds.vocabulary.is_action(np.array(pred.generated_ids)).sum())
        assert action_count == 7
        assert len(pred.generated_ids) <= (5 if pred.modality == "think" else 0) + 7 + 1
    with pytest.raises(ValueError, match="non-empty thought"):
        policy.follow(ref["image"], "  ")


def test_added_tokens_train_after_resizing(cs_dataset: Path, tiny_proc) -> None:
    model = tiny_paligemma(tiny_proc)  # built before the action tokens exist
    ds = HyTDataset(cs_dataset, processor=tiny_proc, seed=0, action_tokens="added", images=False)
    ensure_vocabulary(model, ds.vocabulary, tiny_proc.tokenizer)
    assert model.get_input_embeddings().weight.shape[0] == len(tiny_proc.tokenizer)
    batch = HyTCollator(tiny_proc.tokenizer.pad_token_id)([ds.sample(i) for i in range(0, 40, 5)])
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = [training_step(model, batch, optimizer).loss for _ in range(6)]
    assert all(np.isfinite(losses)) and losses[-1] < losses[0]
