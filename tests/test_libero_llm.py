"""`annotate libero --llm ... --llm-url ...`: the LLM plans the bundled demo through the real HTTP
client against a stub OpenAI-compatible server; answers are cached; bad answers fall back."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from llm_stub import EchoModel, Reply, StubServer, prompt_kind
from typer.testing import CliRunner

from annotate.shards.dataset import data_files
from cli import app

pytestmark = pytest.mark.sim


def _annotate(url: str, cache: Path, out: Path):
    return CliRunner().invoke(app, ["libero", "--llm", "gemma-2-9b", "--llm-url", url, "--llm-cache", str(cache),
                                    "--out", str(out), "--workers", "1", "--images", "none", "--boxes", "projection",
                                    "--quiet", "--overwrite"])


def _episodes(out: Path) -> pd.DataFrame:
    return pd.read_parquet(out / "meta/episodes/chunk-000/file-000.parquet")


class Hallucinating(EchoModel):
    """Plans well, then maps a subtask that is not in the plan, every time it is asked."""

    def __call__(self, body, server):
        if prompt_kind(body) == "subtasks":
            return Reply(json.dumps({"open the microwave": 0}))
        return super().__call__(body, server)


def test_llm_plans_are_used_cached_and_fall_back(tmp_path: Path) -> None:
    with StubServer(EchoModel()) as srv:
        res = _annotate(srv.url, tmp_path / "cache", tmp_path / "a")
        assert res.exit_code == 0, res.output
        # one episode: the plan prompt and the step-to-subtask prompt, asked once each
        assert srv.chat_calls == 2
        kinds = sorted(prompt_kind(b) for b in srv.requests)
        assert kinds == ["plan", "subtasks"]
        ep = _episodes(tmp_path / "a").iloc[0]
        assert ep["hyt/plan_source"] == "llm" and ep["hyt/llm_model"] == "google/gemma-2-9b-it"
        assert ep["hyt/llm_backend"] == "openai-http" and ep["hyt/llm_fallback_reason"] == ""
        assert ep["hyt/llm_plan_attempts"] == 1 and ep["hyt/llm_subtask_attempts"] == 1
        frames = pd.concat(pd.read_parquet(p) for p in data_files(tmp_path / "a"))
        instruction = frames["task_prompt"].iloc[0].removeprefix("What should the robot do to ").rstrip("?")
        # the task prompt lower-cases the instruction's first letter; the LLM's plan quotes it as written
        assert frames["thought"].str.lower().str.startswith(f"plan: reach for the object to {instruction.lower()}").all()
        assert frames["subtask_index"].iloc[0] == 0 and frames["subtask_index"].iloc[-1] == 1

        # the same command again: every answer comes from the cache
        res = _annotate(srv.url, tmp_path / "cache", tmp_path / "b")
        assert res.exit_code == 0, res.output
        assert srv.chat_calls == 2
        assert _episodes(tmp_path / "b")["hyt/plan_source"].iloc[0] == "llm"

    with StubServer(Hallucinating()) as srv:
        res = _annotate(srv.url, tmp_path / "cache2", tmp_path / "c")
        assert res.exit_code == 0, res.output
        ep = _episodes(tmp_path / "c").iloc[0]
        assert ep["hyt/plan_source"] == "grounded"
        assert "open the microwave" in ep["hyt/llm_fallback_reason"]
        assert ep["hyt/llm_subtask_attempts"] == 3  # asked again with the error, up to --llm-max-attempts


def test_missing_server_fails_at_start_with_one_message(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["libero", "--llm", "gemma-2-9b", "--llm-url", "http://127.0.0.1:9/v1",
                                   "--out", str(tmp_path / "o"), "--quiet"])
    assert res.exit_code == 2
    assert "127.0.0.1:9" in " ".join(res.output.split())
    assert not (tmp_path / "o").exists()
