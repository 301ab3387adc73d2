"""The thin HyT trainer module: act / think / follow samples from annotated shards, action tokens,
a training step and inference in the three modes (Hybrid Training, see the paper's Method).

Plain samples (no tokenizer), e.g. to inspect what training will see::

    from annotate.hyt import HyTDataset
    ds = HyTDataset("runs/cs3000", processor=None, weights={"act": 0.25, "think": 0.5, "follow": 0.25}, seed=0)
    sample = next(iter(ds))   # {"modality", "prompt", "target", "action", "action_bins", "image", ...}

Training a PaliGemma-style model (here the tiny offline one; a real one loads the same way)::

    import torch
    from torch.utils.data import DataLoader
    from annotate.hyt import HyTCollator, HyTDataset, HyTPolicy, training_step
    from annotate.hyt.tiny import dataset_texts, tiny_paligemma, tiny_processor

    processor = tiny_processor(dataset_texts("runs/cs3000"))   # or PaliGemmaProcessor.from_pretrained(...)
    ds = HyTDataset("runs/cs3000", processor=processor, weights={"act": 0.25, "think": 0.5, "follow": 0.25}, seed=0)
    model = tiny_paligemma(processor)
    loader = DataLoader(ds, batch_size=32, num_workers=4, collate_fn=HyTCollator(processor.tokenizer.pad_token_id))
    optimizer = torch.optim.Adam(model.parameters(), lr=2e-5)   # the paper's learning rate
    for epoch in range(10):
        ds.set_epoch(epoch)                                    # redraw modalities, reshuffle episodes
        for batch in loader:
            result = training_step(model, batch, optimizer)   # result.loss, result.loss_by_modality

    policy = HyTPolicy.from_dataset(model, ds)
    policy.act(image, "What should the robot do to stack the cubes?", gripper_text)       # actions
    policy.think(image, "What should the robot do to stack the cubes?", gripper_text)     # thought + actions
    policy.follow(image, "move to the red cube, move: left", gripper_text)                # actions

From the shell: `annotate hyt preview runs/cs3000 -n 8` prints formatted samples.

Modules: modality (sampling), action_tokenizer (bins, token ids), formats (prompt / target text),
shards (reading the dataset), samples (plain samples), encode (model inputs), dataset
(HyTDataset), collate, train, inference, tiny (offline model and processor).
"""

from annotate.hyt.action_tokenizer import ActionTokenizer, ActionVocabulary
from annotate.hyt.collate import HyTCollator, model_inputs
from annotate.hyt.dataset import HyTDataset
from annotate.hyt.inference import HyTPolicy, Prediction
from annotate.hyt.modality import DEFAULT_WEIGHTS, MODALITIES, MODALITY_TOKENS, ModalitySampler
from annotate.hyt.samples import PlainSample
from annotate.hyt.shards import DatasetError
from annotate.hyt.train import StepResult, ensure_vocabulary, training_step

__all__ = [
    "ActionTokenizer", "ActionVocabulary", "DEFAULT_WEIGHTS", "DatasetError", "HyTCollator", "HyTDataset",
    "HyTPolicy", "MODALITIES", "MODALITY_TOKENS", "ModalitySampler", "PlainSample", "Prediction", "StepResult",
    "ensure_vocabulary", "model_inputs", "training_step",
]
