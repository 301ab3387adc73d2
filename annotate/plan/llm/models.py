"""Which model a `--llm` name means, and where its weights are on this machine (never downloaded).

Annotation runs offline: weights are looked up in a local folder or in the Hugging Face cache
(`HF_HUB_CACHE` / `HF_HOME`) with network look-ups disabled, and a miss is reported once, at
start, with every place that was searched and the commands that would provide the weights
(`hf download`, and for a gated model such as Gemma the licence and login steps before it).
"""

from __future__ import annotations

import os
from pathlib import Path

from annotate.plan.llm.types import LLMSetupError

# Short names people type -> the instruction-tuned checkpoints the paper's prompts were written for.
MODEL_ALIASES: dict[str, str] = {
    "gemma-2-9b": "google/gemma-2-9b-it",
    "gemma-2-2b": "google/gemma-2-2b-it",
    "gemma-2-27b": "google/gemma-2-27b-it",
}

_WEIGHT_SUFFIXES = (".safetensors", ".bin", ".pt", ".pth", ".gguf")


def resolve_model(name: str) -> str:
    """`gemma-2-9b` -> `google/gemma-2-9b-it`; any other id or path passes through unchanged."""
    name = name.strip()
    if not name:
        raise LLMSetupError("--llm is empty; pass a model id such as gemma-2-9b or google/gemma-2-9b-it")
    return MODEL_ALIASES.get(name.lower(), name)


def hf_cache_dir() -> Path:
    """The Hugging Face hub cache folder this process would read."""
    try:
        from huggingface_hub import constants

        return Path(constants.HF_HUB_CACHE)
    except ImportError:
        home = os.environ.get("HF_HOME", str(Path.home() / ".cache" / "huggingface"))
        return Path(os.environ.get("HF_HUB_CACHE", str(Path(home) / "hub")))


def _check_weights_folder(folder: Path, model: str) -> Path:
    if not (folder / "config.json").is_file():
        raise LLMSetupError(f"{folder} has no config.json, so it is not a transformers checkpoint of {model}; "
                            "point --llm at the folder that holds config.json and the weight files")
    if not any(p.suffix in _WEIGHT_SUFFIXES for p in folder.iterdir()):
        raise LLMSetupError(f"{folder} has a config.json but no weight files (*.safetensors / *.bin) for {model}; "
                            "the download was probably interrupted: download it again")
    return folder


def locate_weights(model: str) -> Path:
    """The folder with `model`'s config and weights: `model` itself when it is a folder, else its
    snapshot in the Hugging Face cache. Raises LLMSetupError naming both places when neither has it."""
    as_path = Path(model).expanduser()
    if as_path.is_dir():
        return _check_weights_folder(as_path.resolve(), model)
    cache = hf_cache_dir()
    looks_like_path = model.startswith((".", "/", "~")) or model.count("/") > 1
    if not looks_like_path:
        try:
            from huggingface_hub import snapshot_download
            from huggingface_hub.errors import LocalEntryNotFoundError

            try:
                folder = Path(snapshot_download(model, local_files_only=True))
            except (LocalEntryNotFoundError, FileNotFoundError, OSError, ValueError):
                folder = None
            if folder is not None and folder.is_dir():
                return _check_weights_folder(folder, model)
        except ImportError:
            pass
    raise LLMSetupError(
        f"no local weights for {model}: looked for a folder {as_path} and for a snapshot of {model} in the "
        f"Hugging Face cache {cache} (downloads are off during annotation). Provide them on a machine with "
        f"network: {download_steps(model)} (then copy {cache} here or set HF_HOME); "
        f"or pass --llm /path/to/{model.split('/')[-1]} (a folder with config.json and *.safetensors), "
        f"or serve the model (e.g. `vllm serve {model}`) and pass --llm-url http://127.0.0.1:8000/v1"
    )


# Model families whose weights the Hub serves only to logged-in users who accepted the licence.
GATED_PREFIXES = ("google/gemma",)


def download_steps(model: str) -> str:
    """How to fetch `model` with today's tools: huggingface_hub's `hf` command (it no longer
    ships `huggingface-cli`), after the licence and login steps a gated model needs, since
    without them the download fails with a 401 / 403 that does not say why."""
    download = f"`hf download {model}` (huggingface_hub's `hf` command; `huggingface-cli` is no longer shipped)"
    if not model.lower().startswith(GATED_PREFIXES):
        return download
    return (f"{model} is a gated model, so first accept its licence at https://huggingface.co/{model} while logged "
            "in on the website, create a read token at https://huggingface.co/settings/tokens and run "
            f"`hf auth login` with it (or set HF_TOKEN), then {download}")
