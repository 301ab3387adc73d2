"""Model names, the default cache folder and the per-episode provenance columns."""

from __future__ import annotations

from pathlib import Path

import pytest

from annotate.llm import PROVENANCE_FIELDS, LLMSetupError, default_cache_dir, episode_provenance, resolve_model
from llm_episodes import bowl_on_plate, events_fallback


def test_short_names_resolve_and_other_ids_pass_through() -> None:
    assert resolve_model("gemma-2-9b") == "google/gemma-2-9b-it"
    assert resolve_model(" Gemma-2-9B ") == "google/gemma-2-9b-it"
    assert resolve_model("google/gemma-2-9b-it") == "google/gemma-2-9b-it"
    assert resolve_model("Qwen/Qwen2.5-7B-Instruct") == "Qwen/Qwen2.5-7B-Instruct"
    assert resolve_model("/models/gemma") == "/models/gemma"
    with pytest.raises(LLMSetupError, match="--llm is empty"):
        resolve_model("  ")


def test_default_cache_dir_follows_the_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv("HYT_LLM_CACHE", raising=False)
    monkeypatch.setenv("HYT_CACHE", str(tmp_path / "hyt"))
    assert default_cache_dir() == tmp_path / "hyt" / "llm"
    monkeypatch.setenv("HYT_LLM_CACHE", str(tmp_path / "answers"))
    assert default_cache_dir() == tmp_path / "answers"


def test_grounded_plans_get_the_same_provenance_columns() -> None:
    prov = episode_provenance(events_fallback(bowl_on_plate()))
    assert tuple(prov) == PROVENANCE_FIELDS
    assert prov["plan_source"] == "grounded" and prov["llm_model"] == "" and prov["llm_plan_attempts"] == 0
    assert all(isinstance(v, (str, int)) for v in prov.values())  # flat values: one Parquet column each
