"""Plain samples: one frame in one modality, as text and numbers, before any tokenizer.

This is what `HyTDataset(processor=None)` yields and `annotate hyt preview` prints; the encoder
(annotate.hyt.encode) turns exactly these into model inputs, so what a researcher inspects is what
the model is trained on. The image stays JPEG bytes until `decode_image` is called on the sample
that is actually emitted (a shuffle buffer holds many frames that are never decoded twice).
"""

from __future__ import annotations

import io
from typing import Any, TypedDict

import numpy as np
from PIL import Image

from annotate.hyt.action_tokenizer import ActionTokenizer
from annotate.hyt.formats import prompt_text, target_text
from annotate.hyt.modality import MODALITIES
from annotate.hyt.shards import EpisodeFrames


class PlainSample(TypedDict):
    """One training sample in words and numbers.

    modality:     "act" | "think" | "follow"
    prompt:       the instruction text, ending in the modality token
    target:       the language part of the target (the thought in think mode, else "")
    action:       the frame's continuous action (D floats), as stored
    action_bins:  its bins (D ints in [0, 256)), which become the action tokens
    image:        a PIL RGB image, or None without images
    index, episode_index, frame_index: where the frame is in the dataset
    thought:      the frame's thought (None when it has none), whatever the modality
    """

    modality: str
    prompt: str
    target: str
    action: list[float]
    action_bins: list[int]
    image: Image.Image | None
    index: int
    episode_index: int
    frame_index: int
    thought: str | None


def decode_image(jpeg: bytes) -> Image.Image:
    """JPEG bytes -> an RGB PIL image (decoded now, fully, so errors surface here)."""
    img = Image.open(io.BytesIO(jpeg))
    img.load()
    return img.convert("RGB") if img.mode != "RGB" else img


def plain_sample(frames: EpisodeFrames, row: int, modality_code: int, bins: np.ndarray,
                 decode: bool = True) -> PlainSample:
    """The plain sample of row `row` of an episode in the given modality.

    `bins` are the row's action bins (computed per episode in one vectorised call)."""
    modality = MODALITIES[int(modality_code)]
    thought = frames.thought[row]
    thought = thought if thought and thought.strip() else None
    gripper = frames.gripper_text[row] if frames.gripper_text is not None else None
    image = None
    if frames.jpeg is not None and decode:
        image = decode_image(frames.jpeg[row])
    return PlainSample(
        modality=modality,
        prompt=prompt_text(modality, frames.task_prompt[row], gripper, thought),
        target=target_text(modality, thought),
        action=frames.action[row].tolist(),
        action_bins=bins.tolist(),
        image=image,
        index=int(frames.index[row]),
        episode_index=int(frames.episode_index[row]),
        frame_index=int(frames.frame_index[row]),
        thought=thought,
    )


def describe(sample: PlainSample, tokenizer: ActionTokenizer | None = None) -> dict[str, Any]:
    """A JSON-able view of a plain sample (the image as its size), for previews and logs."""
    out: dict[str, Any] = {k: v for k, v in sample.items() if k != "image"}
    img = sample["image"]
    out["image"] = None if img is None else {"width": img.width, "height": img.height, "mode": img.mode}
    if tokenizer is not None:
        out["action_decoded"] = [round(float(v), 6) for v in tokenizer.decode(np.asarray(sample["action_bins"]))]
    return out
