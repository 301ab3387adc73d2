"""The transformers backend end to end on a tiny random Gemma-2 built here (no download).

The tokenizer is trained in the test with `tokenizers` and given a Gemma-2-style chat template
(no system role: it raises on one). Model and tokenizer are saved to a temporary folder and
loaded back through the same offline path users get (`make_client` -> `locate_weights` ->
`from_pretrained(local_files_only=True)`, HF_HUB_OFFLINE=1), from a plain folder and from a
Hugging Face cache layout.

Two models: the random one babbles, so the planner must re-ask and then fall back; the
"answering" one has its layers' outputs zeroed and its LM head set so that greedy decoding
emits one added token that spells a valid answer to both prompts and then <end_of_turn>,
so the success path (generate -> decode -> parse -> validate -> Plan) runs through the real
generate loop.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import torch
from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
from transformers import Gemma2Config, Gemma2ForCausalLM, PreTrainedTokenizerFast

from annotate.plan.llm import LLMPlanner, LLMSetupError, ResponseCache, locate_weights, make_client
from annotate.plan.llm.hf_client import TransformersClient
from annotate.plan.llm.prompts import plan_prompt
from annotate.plan.llm.types import ChatRequest, Message, Sampling
from llm_episodes import bowl_on_plate, check_plan, events_fallback

GEMMA_STYLE_TEMPLATE = (
    "{{ bos_token }}{% for message in messages %}"
    "{% if message['role'] == 'system' %}{{ raise_exception('System role not supported') }}{% endif %}"
    "{% if (message['role'] == 'user') != (loop.index0 % 2 == 0) %}"
    "{{ raise_exception('Conversation roles must alternate user/assistant/user/assistant/...') }}{% endif %}"
    "{% set role = 'model' if message['role'] == 'assistant' else message['role'] %}"
    "<start_of_turn>{{ role }}\n{{ message['content'] | trim }}<end_of_turn>\n{% endfor %}"
    "{% if add_generation_prompt %}<start_of_turn>model\n{% endif %}"
)
ANSWER = ('{"steps": ["pick up the bowl", "place the bowl on the plate"], "explanations": '
          '["the gripper must hold the bowl", "the bowl must end on the plate"]} '
          '{"pick up the bowl": 0, "place the bowl on the plate": 40}')


def _tokenizer(corpus: list[str]) -> PreTrainedTokenizerFast:
    tok = Tokenizer(models.BPE(unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    specials = ["<pad>", "<eos>", "<bos>", "<unk>", "<start_of_turn>", "<end_of_turn>"]
    trainer = trainers.BpeTrainer(vocab_size=700, special_tokens=specials,
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet(), show_progress=False)
    tok.train_from_iterator(corpus, trainer)
    fast = PreTrainedTokenizerFast(tokenizer_object=tok, bos_token="<bos>", eos_token="<eos>", pad_token="<pad>",
                                   unk_token="<unk>", additional_special_tokens=["<start_of_turn>", "<end_of_turn>"])
    fast.chat_template = GEMMA_STYLE_TEMPLATE
    return fast


def _model(tok: PreTrainedTokenizerFast) -> Gemma2ForCausalLM:
    torch.manual_seed(0)
    end_of_turn = tok.convert_tokens_to_ids("<end_of_turn>")
    config = Gemma2Config(vocab_size=len(tok), hidden_size=64, intermediate_size=128, num_hidden_layers=2,
                          num_attention_heads=2, num_key_value_heads=1, head_dim=32, max_position_embeddings=4096,
                          pad_token_id=tok.pad_token_id, bos_token_id=tok.bos_token_id,
                          eos_token_id=[tok.eos_token_id, end_of_turn], tie_word_embeddings=False)
    model = Gemma2ForCausalLM(config).eval()
    model.generation_config.eos_token_id = [tok.eos_token_id, end_of_turn]
    return model


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    corpus = [plan_prompt(bowl_on_plate(), structured=False), ANSWER, "move forward down close gripper open gripper"] * 3
    tok = _tokenizer(corpus)
    root = tmp_path_factory.mktemp("tiny-gemma")

    random_dir = root / "random"
    _model(tok).save_pretrained(random_dir)
    tok.save_pretrained(random_dir)

    answering = _model(tok)
    tok.add_tokens([ANSWER])  # one token that spells a whole answer
    answering.resize_token_embeddings(len(tok), mean_resizing=False)
    answer_id = tok.convert_tokens_to_ids(ANSWER)
    end_of_turn = tok.convert_tokens_to_ids("<end_of_turn>")
    last_prompt_token = tok(tok.apply_chat_template([{"role": "user", "content": "x"}], tokenize=False,
                                                    add_generation_prompt=True), add_special_tokens=False)["input_ids"][-1]
    with torch.no_grad():
        for layer in answering.model.layers:  # every layer adds nothing: the last hidden state is its own token's
            layer.self_attn.o_proj.weight.zero_()
            layer.mlp.down_proj.weight.zero_()
        normed = {}
        for token in (last_prompt_token, answer_id):
            hidden = answering.model(input_ids=torch.tensor([[token]])).last_hidden_state[0, -1]
            normed[token] = hidden / hidden.norm()
        head = answering.lm_head.weight
        head.zero_()
        head[answer_id] = normed[last_prompt_token]  # after the generation prompt: the answer token
        head[end_of_turn] = normed[answer_id]  # after the answer: end of turn
    answering_dir = root / "answering"
    answering.save_pretrained(answering_dir)
    tok.save_pretrained(answering_dir)

    hub = root / "hub"  # the same checkpoint in a Hugging Face cache layout
    snapshot = hub / "models--tiny-org--tiny-gemma-2" / "snapshots" / "0123abcd"
    snapshot.mkdir(parents=True)
    for f in answering_dir.iterdir():
        (snapshot / f.name).write_bytes(f.read_bytes())
    (hub / "models--tiny-org--tiny-gemma-2" / "refs").mkdir()
    (hub / "models--tiny-org--tiny-gemma-2" / "refs" / "main").write_text("0123abcd")
    return {"random": random_dir, "answering": answering_dir, "hub": hub}


@pytest.fixture(autouse=True)
def offline(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("TRANSFORMERS_OFFLINE", "1")


def test_chat_template_has_no_system_role_and_system_text_is_folded(tiny: dict[str, Path]) -> None:
    client = make_client(str(tiny["random"]))
    assert isinstance(client, TransformersClient) and client.backend == "transformers"
    assert client.context_tokens == 4096 and client.structured_output is False
    text = client.render([Message("system", "You label robot demos."), Message("user", "Plan it.")])
    assert text == "<bos><start_of_turn>user\nYou label robot demos.\n\nPlan it.<end_of_turn>\n<start_of_turn>model\n"
    assert client.count_tokens("move forward down") < len("move forward down")  # the trained BPE merges


def test_random_model_is_asked_again_then_falls_back(tiny: dict[str, Path], tmp_path: Path) -> None:
    inp = bowl_on_plate()
    client = make_client(str(tiny["random"]))
    planner = LLMPlanner(client, ResponseCache(tmp_path), events_fallback, max_attempts=2, plan_max_tokens=8)
    plan = planner.plan(inp)
    check_plan(plan, inp)
    assert plan.source == "grounded" and plan.provenance["llm_backend"] == "transformers"
    assert plan.provenance["llm_plan_attempts"] == 2
    assert plan.provenance["llm_fallback_reason"].startswith("plan answer invalid after 2 attempts")
    assert planner.stats.model_calls == 2 and len(ResponseCache(tmp_path)) == 2
    # Greedy decoding is deterministic: a fresh client gives the cached first answer again.
    first = json.loads(next(p for p in tmp_path.glob("??/*.json")
                            if len(json.loads(p.read_text())["messages"]) == 1).read_text())
    request = ChatRequest((Message("user", first["messages"][0]["content"]),), Sampling(max_tokens=8))
    [(_, fresh)] = list(make_client(str(tiny["random"])).complete([request]))
    assert fresh.text == first["text"]


def test_answering_model_labels_the_episode(tiny: dict[str, Path], tmp_path: Path) -> None:
    inp = bowl_on_plate()
    planner = LLMPlanner(make_client(str(tiny["answering"])), ResponseCache(tmp_path), events_fallback)
    plan = planner.plan(inp)
    check_plan(plan, inp)
    assert plan.source == "llm" and plan.provenance["llm_fallback_reason"] == ""
    assert plan.subtasks == ["pick up the bowl", "place the bowl on the plate"] and plan.starts == [0, 40]
    assert plan.reasoning == ["the gripper must hold the bowl", "the bowl must end on the plate"]
    assert planner.stats.model_calls == 2
    again = LLMPlanner(make_client(str(tiny["answering"])), ResponseCache(tmp_path), events_fallback)
    assert again.plan(inp) == plan and again.stats.model_calls == 0


def test_weights_are_found_in_the_hf_cache_offline(tiny: dict[str, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    from huggingface_hub import constants

    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(tiny["hub"]))
    folder = locate_weights("tiny-org/tiny-gemma-2")
    assert folder.name == "0123abcd" and (folder / "config.json").is_file()
    client = make_client("tiny-org/tiny-gemma-2")
    assert client.model == "tiny-org/tiny-gemma-2"
    [(_, result)] = list(client.complete([ChatRequest((Message("user", "hello"),))]))
    assert result.text == ANSWER


def test_missing_weights_fail_at_start_with_what_was_searched(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from huggingface_hub import constants

    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(tmp_path / "empty-hub"))
    with pytest.raises(LLMSetupError) as err:
        make_client("gemma-2-9b")
    message = str(err.value)
    assert "no local weights for google/gemma-2-9b-it" in message
    assert str(tmp_path / "empty-hub") in message
    assert "`hf download google/gemma-2-9b-it`" in message and "--llm-url" in message
    assert "`huggingface-cli download" not in message
    (tmp_path / "no-weights").mkdir()
    (tmp_path / "no-weights" / "config.json").write_text("{}")
    with pytest.raises(LLMSetupError, match="no weight files"):
        make_client(str(tmp_path / "no-weights"))
