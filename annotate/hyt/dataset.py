"""HyTDataset: act / think / follow samples streamed from the shards of an annotated dataset.

Streaming, because a 3000-demo dataset with JPEGs does not belong in memory and a row group (one
episode) is the natural read unit. Each epoch the episodes are permuted with (seed, epoch), split
across ranks and then DataLoader workers, read one row group at a time, and their frames pass a
shuffle buffer so a batch mixes episodes. What a frame becomes never depends on that plumbing:
its modality is a hash of (seed, epoch, frame index) (annotate.hyt.modality) and its text and
action bins follow from the frame alone, so the same frame is the same sample for any number of
workers or ranks; only the order changes. JPEGs are decoded when a sample leaves the buffer.

Call `set_epoch(e)` before each epoch, as with torch's DistributedSampler, to redraw modalities
and reshuffle (with persistent_workers=True the workers keep the epoch they started with).
With several ranks, each rank streams whole episodes, so ranks can see different frame counts;
cap the steps per epoch (or use drop_last and the smallest rank's count) under DDP.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from torch.utils.data import IterableDataset, get_worker_info

from annotate.hyt.action_tokenizer import ActionTokenizer, ActionVocabulary, TokenMode
from annotate.hyt.encode import SampleEncoder, check_processor
from annotate.hyt.modality import ModalitySampler
from annotate.hyt.samples import PlainSample, plain_sample
from annotate.shards.dataset_open import UnreadableDataset, load_meta_json
from annotate.hyt.shards import DatasetError, EpisodeFrames, EpisodeLocation, ShardReader

_SHUFFLE_SALT = 0x4879_5431  # separates the shuffle's random stream from other uses of the seed


def _tokenizer_from_stats(root: Path) -> ActionTokenizer:
    """The dataset's own action binning; an edited or damaged stats.json is a DatasetError naming it."""
    stats_path = root / "meta" / "stats.json"
    if stats_path.exists():
        try:
            stats = load_meta_json(stats_path)
        except UnreadableDataset as exc:
            raise DatasetError(f"{exc}; re-annotate the dataset with --overwrite to rewrite it") from None
        if not isinstance(stats, dict) or not isinstance(stats.get("action"), dict):
            raise DatasetError(f"{stats_path}: no 'action' statistics object; re-annotate the dataset with --overwrite")
    try:
        return ActionTokenizer.from_dataset(root)
    except FileNotFoundError:
        raise
    except ValueError as exc:
        if str(stats_path) in str(exc):  # the tokenizer's own message names the file and the fix
            raise
        raise DatasetError(f"{stats_path}: the action statistics are not lists of numbers ({exc}); "
                           "re-annotate the dataset with --overwrite") from None
    except (TypeError, AttributeError) as exc:  # e.g. a nested object where numbers belong
        raise DatasetError(f"{stats_path}: the action statistics are not lists of numbers ({exc}); "
                           "re-annotate the dataset with --overwrite") from None


class HyTDataset(IterableDataset):
    """Hybrid Training samples from a dataset folder written by annotate.

    Args:
        root: the dataset folder (data/, meta/).
        processor: a PaliGemma-style processor (image processor + tokenizer): samples are model
            inputs (input_ids, attention_mask, token_type_ids, labels, pixel_values). None: plain
            samples (dicts of text, action values and bins, PIL image), see annotate.hyt.samples.
        weights: modality probabilities, default act 0.25 / think 0.5 / follow 0.25 (must sum to 1).
        seed: fixes the episode order, the shuffle and every modality draw.
        images: read and decode the base camera JPEGs (False: text-only samples).
        shuffle: permute episodes per epoch and mix frames through the buffer; False streams the
            dataset in order (evaluation, previews of whole episodes).
        shuffle_buffer: frames held for mixing (per worker).
        action_tokens: "last" (bins on the vocabulary's last 256 ids) or "added" (<action_NNN>
            tokens added to the processor's tokenizer; resize the model's embeddings after).
        vocab_size: the model's vocabulary size for "last" (default len(tokenizer)); pass
            model.config.text_config.vocab_size when it differs from the tokenizer's length.
        action_tokenizer: binning to use instead of the one from the dataset's meta/stats.json
            (e.g. the training set's when streaming a validation set).
        rank, world_size: this process's share of the episodes under distributed training.
        epoch: the starting epoch (see set_epoch).
    """

    def __init__(
        self,
        root: str | Path,
        processor: Any | None = None,
        weights: Mapping[str, float] | None = None,
        seed: int = 0,
        *,
        images: bool = True,
        shuffle: bool = True,
        shuffle_buffer: int = 1024,
        action_tokens: TokenMode = "last",
        vocab_size: int | None = None,
        action_tokenizer: ActionTokenizer | None = None,
        rank: int = 0,
        world_size: int = 1,
        epoch: int = 0,
    ) -> None:
        super().__init__()
        if not 0 <= rank < world_size:
            raise ValueError(f"rank {rank} must lie in [0, world_size={world_size})")
        if shuffle_buffer < 1:
            raise ValueError(f"shuffle_buffer must be at least 1, got {shuffle_buffer}")
        self.root = Path(root)
        self.reader = ShardReader(self.root, images=images)
        self.sampler = ModalitySampler(dict(weights) if weights is not None else ModalitySampler().weights, seed)
        self.seed = seed
        self.images = images
        self.shuffle = shuffle
        self.shuffle_buffer = shuffle_buffer
        self.rank, self.world_size = rank, world_size
        self.epoch = epoch
        _, p_think, p_follow = self.sampler.probabilities
        if self.reader.num_thoughts == 0 and p_think + p_follow > 0:
            raise DatasetError(
                f"{self.root}: no frame has a thought (the 'thought' column is null everywhere), so think and "
                f"follow samples cannot be made (weights {dict(self.sampler.weights)}). Annotate the dataset with "
                "thoughts, or train act-only with weights={'act': 1.0}"
            )
        self.action_tokenizer = action_tokenizer or _tokenizer_from_stats(self.root)
        if self.action_tokenizer.dims != self.reader.action_dim:
            raise DatasetError(
                f"{self.root}: actions have {self.reader.action_dim} dimensions but the action tokenizer "
                f"has {self.action_tokenizer.dims} (meta/stats.json from another dataset?)"
            )
        self.processor = processor
        self.vocabulary: ActionVocabulary | None = None
        self.encoder: SampleEncoder | None = None
        if processor is not None:
            check_processor(processor)
            self.vocabulary = ActionVocabulary.for_tokenizer(processor.tokenizer, action_tokens, vocab_size,
                                                             self.action_tokenizer.n_bins)
            self.encoder = SampleEncoder(processor, self.vocabulary)
        self._cached: tuple[EpisodeLocation, EpisodeFrames] | None = None

    # ------------------------------------------------------------------ facts

    @property
    def num_frames(self) -> int:
        """Frames in the whole dataset (all ranks): one sample each per epoch."""
        return self.reader.num_frames

    @property
    def num_episodes(self) -> int:
        return len(self.reader.episodes)

    @property
    def thought_fraction(self) -> float:
        return self.reader.num_thoughts / max(self.reader.num_frames, 1)

    def set_epoch(self, epoch: int) -> None:
        """Redraw the modalities and the order for this epoch (call before iterating)."""
        self.epoch = int(epoch)

    # ------------------------------------------------------------------ streaming

    def episode_order(self, epoch: int | None = None) -> list[EpisodeLocation]:
        """All episodes in this epoch's order (before the split across ranks and workers)."""
        episodes = list(self.reader.episodes)
        if not self.shuffle:
            return episodes
        epoch = self.epoch if epoch is None else epoch
        perm = np.random.default_rng([self.seed, epoch, _SHUFFLE_SALT]).permutation(len(episodes))
        return [episodes[i] for i in perm]

    def _share(self) -> tuple[list[EpisodeLocation], np.random.Generator]:
        info = get_worker_info()
        worker, workers = (info.id, info.num_workers) if info is not None else (0, 1)
        mine = self.episode_order()[self.rank :: self.world_size][worker::workers]
        rng = np.random.default_rng([self.seed, self.epoch, _SHUFFLE_SALT, self.rank, self.world_size, worker, workers])
        return mine, rng

    def __iter__(self) -> Iterator[Any]:
        episodes, rng = self._share()
        buffer: list[tuple[EpisodeFrames, int, int, np.ndarray]] = []
        for loc in episodes:
            frames = self.reader.read(loc)
            codes = self.sampler.draw(frames.index, frames.has_thought, self.epoch)
            bins = self.action_tokenizer.encode(frames.action)
            for row in range(len(frames.index)):
                item = (frames, row, int(codes[row]), bins[row])
                if not self.shuffle:
                    yield self._finish(item)
                elif len(buffer) < self.shuffle_buffer:
                    buffer.append(item)
                else:
                    j = int(rng.integers(len(buffer)))
                    out, buffer[j] = buffer[j], item
                    yield self._finish(out)
        for j in rng.permutation(len(buffer)):
            yield self._finish(buffer[j])

    def _finish(self, item: tuple[EpisodeFrames, int, int, np.ndarray]) -> Any:
        frames, row, code, bins = item
        try:
            sample = plain_sample(frames, row, code, bins)
        except OSError as exc:  # PIL: a JPEG that does not decode (UnidentifiedImageError is an OSError)
            episode = int(frames.episode_index[row])
            loc = next(e for e in self.reader.episodes if e.episode_index == episode)
            raise DatasetError(
                f"{loc.file} row group {loc.row_group} (episode {episode}) frame {int(frames.frame_index[row])}: "
                f"the image does not decode ({exc}). Run `annotate validate {self.root}` for every problem, "
                "and re-annotate with --overwrite"
            ) from None
        return sample if self.encoder is None else self.encoder.encode(sample)

    # ------------------------------------------------------------------ random access

    def sample(self, index: int, epoch: int | None = None) -> PlainSample | dict[str, Any]:
        """The sample of global frame `index` in `epoch` (default: the current one), read directly.

        The streamed sample of that frame is identical; this is for inspection and tests, not
        for training loops (it reads the frame's whole row group)."""
        loc, row = self.reader.locate_index(index)
        if self._cached is not None and self._cached[0] == loc:
            frames = self._cached[1]
        else:
            frames = self.reader.read(loc)
            self._cached = (loc, frames)
        epoch = self.epoch if epoch is None else epoch
        code = self.sampler.draw(frames.index[row : row + 1], frames.has_thought[row : row + 1], epoch)[0]
        bins = self.action_tokenizer.encode(frames.action[row])
        return self._finish((frames, row, int(code), bins))
