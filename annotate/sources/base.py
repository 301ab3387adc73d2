"""The one contract every source implements, and the records it hands the pipeline.

Why a contract: a command, the validator and the `--demos` selector then treat every source the
same way, so a new source is one folder (`sources/<name>/`) plus one registry line
(`sources/__init__.py`), and nothing shared changes. A source is a stateless object with
class-level facts (its name, its own frame columns, its selection strata) and five methods; the
methods delegate to the source's module-level functions, which tests and benchmarks call directly.

Flow: `list_episodes` (cheap refs + listing rejects, no arrays loaded) -> `make_options` (the
frozen, picklable options of this run, checked against what the listing found) -> `spec` (what
the writer needs: fps, robot, dimensions, names, columns) -> `stages` (passes over the pending
episodes before labelling, e.g. LIBERO's LLM plan-ahead) -> `annotate_episode` per episode on the
workers.

A source may also know its ground truth (`Truth`, registered beside it): where the truth lies
beside an input, and how a dataset of this source scores against it. `annotate report` finds the
scorer by the dataset's source name through the registry and knows no source itself.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Protocol, runtime_checkable

import pyarrow as pa

from annotate.episode import AnnotatedEpisode, EpisodeRef
from annotate.scores import LabelledEpisode, Metric, Scores
from annotate.shards.schema import FieldSpec, frame_schema
from annotate.subset import Strata


# Runs a module-level fn(item, ctx) over items on the executor; the results in item order.
MapItems = Callable[[Callable[[Any, Any], Any], Sequence[Any]], list[Any]]


# `scan(fn, refs, value)` -> [fn(ref, value) per ref], in ref order (None for a ref whose worker kept dying).
Scan = Callable[[Callable[[EpisodeRef, Any], Any], Sequence[EpisodeRef], Any], list[Any]]


def in_process(fn: Callable[[EpisodeRef, Any], Any], refs: Sequence[EpisodeRef], value: Any) -> list[Any]:
    """A scan in this process: `Listing.scan`'s stand-in outside a command."""
    return [fn(ref, value) for ref in refs]


@dataclass
class Listing:
    """What a source found under an input: the usable episodes, the refused ones (each
    {"episode", "file", "reason"}; the run adds "stage": "listing"), the words for "no usable
    <found> under <input>", and facts `make_options` needs (LIBERO's image sizes, teleop's layout)."""

    refs: list[EpisodeRef]
    rejects: list[dict[str, str]] = field(default_factory=list)
    found: str = "episodes"
    facts: dict[str, Any] = field(default_factory=dict)
    # Where `make_options` runs a per-episode read (teleop's gripper polarity): `scan(fn, refs,
    # value)` -> [fn(ref, value) per ref], in ref order. The command points it at the run's
    # executor, so those reads keep the workers' memory limit; None: in this process.
    scan: Scan | None = None


@dataclass(frozen=True)
class SourceSpec:
    """A source as the pipeline and the writer see it for one run. `annotate` must be a
    module-level function (it is shipped to worker processes) and `options` picklable."""

    name: str
    fps: float
    robot_type: str
    dims: dict[str, int]
    feature_names: dict[str, list[str]]
    episode_fields: list[str]
    annotate: Callable[[EpisodeRef, Any], AnnotatedEpisode]
    options: Any
    options_dict: dict[str, Any]
    with_images: bool
    image_size: int | None
    # The source's own frame columns (its frame_columns.COLUMNS), after the common ones of frame.json.
    columns: tuple[FieldSpec, ...] = ()
    # Pass-through columns found in the input (teleop), appended after ours.
    extra_fields: tuple[pa.Field, ...] = ()
    # (height, width, channels) of pass-through image columns that are not --image-size squares.
    image_shapes: dict[str, tuple[int, int, int]] = field(default_factory=dict)
    # Episode fields whose values the manifest counts over the annotated episodes ("episode_counts").
    counted_fields: tuple[str, ...] = ()
    # The source's --demos strata (the manifest's selection composition nests by them).
    strata: Strata = Strata()

    def schema(self) -> pa.Schema:
        return frame_schema().arrow_schema(self.dims, self.with_images, self.columns, self.extra_fields)


@dataclass(frozen=True)
class Stage:
    """A pass over the pending episodes that runs before labelling (LIBERO: plan every episode
    with the LLM, so `--llm-concurrency` requests stay in flight whatever `--workers` says).

    `map(ref, context)` is module-level (it may run on worker processes) and returns a result, or
    None to skip the episode (its labelling reports the problem); `reduce` gets the results of one
    batch, in ref order, in the driver."""

    name: str
    map: Callable[[EpisodeRef, Any], Any]
    context: Any
    reduce: Callable[[list[Any]], Any]


@runtime_checkable
class Source(Protocol):
    """One input format. Errors: `list_episodes` and `make_options` raise ValueError or
    FileNotFoundError with what to do (a usage error, exit 2, nothing written);
    `annotate_episode` raises EpisodeError for one bad episode (rejected, the rest annotated)."""

    name: ClassVar[str]
    columns: ClassVar[tuple[FieldSpec, ...]]
    strata: ClassVar[Strata]

    def list_episodes(self, input: Path, settings: Mapping[str, Any], map_items: MapItems | None = None) -> Listing:
        """`map_items(fn, items)`: [fn(item, None) for item in items] on the run's executor, in order
        (a source lists big inputs in parts there: the driver only joins them)."""
        ...

    def make_options(self, listing: Listing, selected: list[EpisodeRef], settings: Mapping[str, Any]) -> Any: ...

    def spec(self, options: Any) -> SourceSpec: ...

    def annotate_episode(self, ref: EpisodeRef, options: Any) -> AnnotatedEpisode: ...

    def stages(self, options: Any) -> Sequence[Stage]: ...


@runtime_checkable
class Truth(Protocol):
    """How a report scores a dataset of one source against the ground truth recorded beside its
    input (a generator's phases files, a recorder's truth file, the demos themselves).

    `find(base, manifest)`: `base` is `annotate report --truth`, else the input the manifest
    names; returns what `score` reads (files, a folder) or None when `base` holds no truth of this
    source. `score(found, manifest, episodes)` fills `Scores(source, truth-in-words, metrics)`
    with the errors it measures (each key declared in `metrics`); a truth file that does not fit
    is a line in `Scores.notes`, never an exception, and the other episodes are still scored.
    Every truth file is read bounded (annotate.scores.read_truth_json): it may be hostile too.
    `given` says in words what `--truth` takes for this source (the report's hint)."""

    metrics: ClassVar[Mapping[str, Metric]]
    given: ClassVar[str]

    def find(self, base: Path, manifest: Mapping[str, Any]) -> Any | None: ...

    def score(self, found: Any, manifest: Mapping[str, Any], episodes: Sequence[LabelledEpisode]) -> Scores: ...
