"""Action bins: quantile ranges from meta/stats.json, absolute gripper, round trip, token ids."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from hyt_fixtures import *  # noqa: F403

from annotate.hyt.action_tokenizer import ADDED_TOKEN, ActionTokenizer, ActionVocabulary
from annotate.hyt.shards import ShardReader

LOW = np.array([-0.25, -0.2, -0.1, -0.3, 0.0, 0.0, -1.0])
HIGH = np.array([0.25, 0.3, 0.25, 0.3, 0.0, 0.0, 1.0])
ABS = (False, False, False, False, False, False, True)


def make() -> ActionTokenizer:
    return ActionTokenizer(LOW, HIGH, ABS)


@settings(max_examples=200, deadline=None)
@given(u=arrays(np.float64, (7,), elements=st.floats(0.0, 1.0)))
def test_round_trip_error_within_half_a_bin_inside_the_range(u: np.ndarray) -> None:
    tok = make()
    x = LOW + u * (HIGH - LOW)
    bins = tok.encode(x)
    assert bins.dtype == np.int64 and np.all((bins >= 0) & (bins < 256))
    err = np.abs(tok.decode(bins) - x)
    # The bound is one bin width; uniform bins with centres give half of it.
    assert np.all(err <= tok.bin_width / 2 + 1e-6)
    assert np.all(err <= tok.bin_width + 1e-6)


def test_bin_widths_deltas_over_quantiles_gripper_over_levels() -> None:
    tok = make()
    assert tok.bin_width[:4] == pytest.approx((HIGH[:4] - LOW[:4]) / 256)
    assert tok.bin_width[6] == pytest.approx(2.0 / 255)
    assert tok.bin_width[4] == 0.0


def test_binary_vacuum_and_range_ends_round_trip_exactly() -> None:
    tok = make()
    x = np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]])
    bins = tok.encode(x)
    assert bins[:, 6].tolist() == [0, 255]
    assert tok.decode(bins)[:, 6].tolist() == [-1.0, 1.0]


def test_values_outside_the_quantiles_are_clipped_into_the_end_bins() -> None:
    tok = make()
    x = np.array([[-9.0, 9.0, -9.0, 9.0, 5.0, -5.0, 3.0]])
    bins = tok.encode(x)[0]
    assert bins.tolist() == [0, 255, 0, 255, 0, 0, 255]
    dec = tok.decode(bins)
    assert dec[0] == pytest.approx(LOW[0] + tok.bin_width[0] / 2)
    assert dec[4] == 0.0 and dec[5] == 0.0  # constant dims decode to their constant
    assert dec[6] == 1.0


def test_bad_inputs_are_refused() -> None:
    tok = make()
    with pytest.raises(ValueError, match="7 dimensions|dimensions"):
        tok.encode(np.zeros(6))
    with pytest.raises(ValueError, match="NaN"):
        tok.encode(np.full(7, np.nan))
    with pytest.raises(ValueError, match=r"\[0, 256\)"):
        tok.decode(np.full(7, 256))
    with pytest.raises(ValueError, match="inverted"):
        ActionTokenizer(HIGH, LOW, ABS)


def test_from_dataset_uses_q01_q99_for_deltas_and_min_max_for_the_gripper(cs_dataset: Path) -> None:
    stats = json.loads((cs_dataset / "meta" / "stats.json").read_text())["action"]
    tok = ActionTokenizer.from_dataset(cs_dataset)
    assert tok.low[:6] == pytest.approx(stats["q01"][:6]) and tok.high[:6] == pytest.approx(stats["q99"][:6])
    assert tok.low[6] == stats["min"][6] and tok.high[6] == stats["max"][6]
    assert tok.names == ("dx", "dy", "dz", "drx", "dry", "drz", "vacuum")
    reader = ShardReader(cs_dataset, images=False)
    actions = np.concatenate([reader.read(loc).action for loc in reader.episodes])
    bins = tok.encode(actions)
    dec = tok.decode(bins)
    inside = (actions >= tok.low) & (actions <= tok.high)
    assert inside.mean() > 0.95
    assert np.all(np.abs(dec - actions)[inside] <= np.broadcast_to(tok.bin_width, actions.shape)[inside] + 1e-6)
    assert set(np.unique(dec[:, 6])) <= {-1.0, 1.0}  # the vacuum stays binary
    again = ActionTokenizer.from_dict(json.loads(json.dumps(tok.to_dict())))
    assert np.array_equal(again.encode(actions), bins)


def test_missing_stats_entries_name_the_file_and_what_to_do(cs_dataset: Path, tmp_path: Path) -> None:
    broken = tmp_path / "broken"
    shutil.copytree(cs_dataset / "meta", broken / "meta")
    stats = json.loads((broken / "meta" / "stats.json").read_text())
    del stats["action"]["q99"]
    (broken / "meta" / "stats.json").write_text(json.dumps(stats))
    with pytest.raises(ValueError, match=r"stats\.json: no 'action' -> 'q99' entry.*Re-annotate"):
        ActionTokenizer.from_dataset(broken)
    (broken / "meta" / "stats.json").unlink()
    with pytest.raises(FileNotFoundError, match="stats.json is missing"):
        ActionTokenizer.from_dataset(broken)


def test_last_ids_vocabulary_round_trip() -> None:
    vocab = ActionVocabulary.last_ids(1000)
    assert vocab.token_ids.tolist() == list(range(744, 1000))
    bins = np.arange(256)
    assert np.array_equal(vocab.bins(vocab.ids(bins)), bins)
    assert vocab.is_action(np.array([743, 744, 999, 1000, -1])).tolist() == [False, True, True, False, False]
    with pytest.raises(ValueError, match="not action tokens"):
        vocab.bins(np.array([5]))
    with pytest.raises(ValueError, match="cannot give"):
        ActionVocabulary.last_ids(200)


def test_last_ids_of_a_paligemma_processor_are_loc_seg_tokens(tiny_proc) -> None:
    vocab = ActionVocabulary.for_tokenizer(tiny_proc.tokenizer, "last")
    tokens = tiny_proc.tokenizer.convert_ids_to_tokens(vocab.token_ids.tolist())
    assert all(t.startswith("<loc") or t.startswith("<seg") for t in tokens)


def test_added_tokens_vocabulary_is_idempotent_and_named(tiny_proc) -> None:
    tok = tiny_proc.tokenizer
    before = len(tok)
    vocab = ActionVocabulary.for_tokenizer(tok, "added")
    assert len(tok) == before + 256
    assert ActionVocabulary.for_tokenizer(tok, "added").token_ids.tolist() == vocab.token_ids.tolist()
    assert len(tok) == before + 256
    assert tok.convert_ids_to_tokens(vocab.ids(np.array([0, 255])).tolist()) == [ADDED_TOKEN.format(0), ADDED_TOKEN.format(255)]
    with pytest.raises(ValueError, match="'last' or 'added'"):
        ActionVocabulary.for_tokenizer(tok, "middle")  # type: ignore[arg-type]
