"""Model names, the default cache folder and the per-episode provenance columns."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

import typer
from typer.testing import CliRunner

from annotate.plan.llm import cli_options as o
from annotate.plan.llm import PROVENANCE_FIELDS, LLMSetupError, default_cache_dir, episode_provenance, resolve_model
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


def test_provenance_rows_make_typed_meta_episodes_columns() -> None:
    import pyarrow as pa

    from annotate.plan.contract import Plan

    llm = Plan(["pick up the bowl"], [0], ["grasp it"], "llm",
               {"llm_model": "google/gemma-2-9b-it", "llm_backend": "vllm", "llm_prompt_hash": "0123456789abcdef",
                "llm_plan_attempts": 1, "llm_subtask_attempts": 2, "llm_step_table": "ranges", "llm_fallback_reason": ""})
    grounded = events_fallback(bowl_on_plate())
    rows = [{f"hyt/{k}": v for k, v in episode_provenance(p).items()} for p in (llm, grounded)]
    table = pa.Table.from_pylist(rows)  # what annotate.shards.dataset writes to meta/episodes
    assert table.schema.field("hyt/llm_plan_attempts").type == pa.int64()
    assert table.schema.field("hyt/llm_fallback_reason").type == pa.string()
    assert table.column("hyt/plan_source").to_pylist() == ["llm", "grounded"]


def test_cli_options_plug_into_a_typer_command(tmp_path: Path) -> None:
    app = typer.Typer()
    seen = {}

    @app.command()
    def libero(llm: o.LLM = None, llm_url: o.LLMUrl = None, llm_backend: o.LLMBackend = "auto",
               llm_concurrency: o.LLMConcurrency = 8, llm_cache: o.LLMCache = None, llm_timeout: o.LLMTimeout = 120.0,
               llm_retries: o.LLMRetries = 4, llm_max_attempts: o.LLMMaxAttempts = 3,
               llm_context_tokens: o.LLMContextTokens = None) -> None:
        seen.update(locals())

    result = CliRunner().invoke(app, ["--llm", "gemma-2-9b", "--llm-url", "http://127.0.0.1:8000/v1",
                                      "--llm-concurrency", "32", "--llm-cache", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert seen["llm"] == "gemma-2-9b" and seen["llm_concurrency"] == 32 and seen["llm_cache"] == tmp_path
    assert CliRunner().invoke(app, ["--llm-concurrency", "0"]).exit_code == 2


def test_missing_weights_name_todays_download_and_gemmas_licence_step(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A new user with no weights reads the `hf` command the installed huggingface_hub ships, and,
    for Gemma, that the licence must be accepted and a token logged in before the download."""
    import shutil

    from huggingface_hub import constants

    from annotate.plan.llm.models import locate_weights

    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(tmp_path / "empty-hub"))
    assert shutil.which("hf", path=str(Path(sys.executable).parent)), "huggingface_hub no longer installs `hf`"
    with pytest.raises(LLMSetupError) as err:
        locate_weights("google/gemma-2-9b-it")
    message = str(err.value)
    gated = message.index("google/gemma-2-9b-it is a gated model")
    assert gated < message.index("https://huggingface.co/google/gemma-2-9b-it") < message.index("`hf auth login`") \
        < message.index("`hf download google/gemma-2-9b-it`")
    assert "`huggingface-cli download" not in message
    with pytest.raises(LLMSetupError) as err:
        locate_weights("Qwen/Qwen2.5-7B-Instruct")
    assert "`hf download Qwen/Qwen2.5-7B-Instruct`" in str(err.value) and "gated" not in str(err.value)
