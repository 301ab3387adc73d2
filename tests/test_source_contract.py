"""Every registered source is on the one contract; stages run over the pending episodes only."""

from pathlib import Path

import pytest
from rich.console import Console

from annotate.episode import EpisodeRef
from annotate.executors.local import InlineExecutor
from annotate.pipeline import _run_stages
from annotate.shards.schema import FieldSpec
from annotate.sources import REGISTRY, UnknownSource, get_source, load_command
from annotate.sources.base import Source, Stage


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_registered_sources_implement_the_contract(name):
    source = get_source(name)
    assert isinstance(source, Source)
    assert source.name == name
    assert all(isinstance(c, FieldSpec) for c in source.columns)
    assert len(source.strata.weights) <= len(source.strata.levels)
    assert load_command(name).registered_callback is not None  # `annotate <name>` itself


def test_unknown_source_names_the_known_ones():
    with pytest.raises(UnknownSource, match="known: clevrskills, teleop, libero"):
        get_source("oxe")


def test_only_an_llm_planner_declares_a_stage():
    from annotate.sources.libero.source import LiberoOptions

    assert tuple(get_source("libero").stages(LiberoOptions())) == ()
    assert tuple(get_source("clevrskills").stages(None)) == ()


def _double(ref, ctx):
    return None if ref.key.endswith("skip") else (ref.key, ctx)


def test_stages_map_in_ref_order_skip_none_and_reduce_per_batch(monkeypatch):
    import annotate.pipeline as pipeline

    monkeypatch.setattr(pipeline, "STAGE_BATCH", 2)
    refs = [EpisodeRef("x", k, Path(k), "") for k in ("a", "b-skip", "c", "d", "e")]
    batches = []
    _run_stages(InlineExecutor(), [Stage("test", _double, 7, batches.append)], refs, Console(quiet=True), False)
    assert batches == [[("a", 7)], [("c", 7), ("d", 7)], [("e", 7)]]
    _run_stages(InlineExecutor(), [Stage("test", _double, 7, batches.append)], [], Console(quiet=True), False)
    assert len(batches) == 3  # nothing pending (a resumed or complete run): nothing asked
