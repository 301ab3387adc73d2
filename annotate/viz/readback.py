"""Read an .rrd back into rows per entity, with Rerun's own reader (`rerun.chunk.RrdReader`).

`annotate view --save` uses it to report what the file really holds (not what was meant to be
written), and the tests use it to check entities, frame counts and thought texts frame by frame.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rerun.chunk import RrdReader

from annotate.viz.record import TIMELINE

_TABS_KIND = 1  # ContainerKind.Tabs in the blueprint store


@dataclass
class EntityRows:
    """Everything logged to one entity: the frame of each temporal row, and each component's
    values in the same order (static rows have frame None and come first)."""

    frames: list[int | None] = field(default_factory=list)
    components: dict[str, list[Any]] = field(default_factory=lambda: defaultdict(list))

    def temporal_frames(self) -> list[int]:
        return [f for f in self.frames if f is not None]

    def at(self, component: str) -> dict[int, Any]:
        """frame -> value of `component` (e.g. 'TextDocument:text') for temporal rows."""
        return {f: v for f, v in zip(self.frames, self.components[component]) if f is not None}

    def single_at(self, component: str) -> dict[int, Any]:
        """frame -> the one instance of `component` logged then (a text, a position), None if empty."""
        return {f: (v[0] if v else None) for f, v in self.at(component).items()}


@dataclass(frozen=True)
class BlueprintView:
    class_identifier: str  # e.g. 'Spatial3D', 'TextDocument', 'StateTimeline'
    origin: str


@dataclass
class RrdContents:
    entities: dict[str, EntityRows]
    views: list[BlueprintView]
    tab_names: list[str]


def read_rrd(path: str | Path, keep: Callable[[str], bool] | None = None) -> RrdContents:
    """Every entity of the file's first recording (or those `keep` accepts), and its blueprint."""
    reader = RrdReader(str(path))
    rows: dict[str, list[tuple[int | None, dict[str, Any]]]] = defaultdict(list)
    for chunk in reader.stream().to_chunks():
        entity = chunk.entity_path
        if entity.startswith("/__") or (keep is not None and not keep(entity.lstrip("/"))):
            continue  # recording properties, or not asked for
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if ":" in n]
        frames = batch.column(TIMELINE).to_pylist() if TIMELINE in batch.schema.names else [None] * batch.num_rows
        values = {n: batch.column(n).to_pylist() for n in names}
        for r, frame in enumerate(frames):
            rows[entity].append((frame, {n: values[n][r] for n in names}))
    entities: dict[str, EntityRows] = {}
    for entity, items in rows.items():
        items.sort(key=lambda item: (item[0] is not None, item[0] or 0))
        out = EntityRows()
        keys = sorted({k for _, comps in items for k in comps})
        for frame, comps in items:
            out.frames.append(frame)
            for k in keys:
                out.components[k].append(comps.get(k))
        entities[entity.lstrip("/")] = out
    views, tabs = _blueprint(reader)
    return RrdContents(entities=entities, views=views, tab_names=tabs)


def _blueprint(reader: RrdReader) -> tuple[list[BlueprintView], list[str]]:
    """The views (class and origin) and the tab names of the file's blueprint."""
    stores = reader.blueprints()
    if not stores:
        return [], []
    latest: dict[str, dict[str, Any]] = {}
    for chunk in reader.stream(store=stores[0]).to_chunks():
        batch = chunk.to_record_batch()
        if batch.num_rows:
            entry = latest.setdefault(chunk.entity_path.lstrip("/"), {})
            entry.update({n: batch.column(n).to_pylist()[-1] for n in batch.schema.names if ":" in n})
    views = [BlueprintView(_mono(e["ViewBlueprint:class_identifier"]), str(_mono(e.get("ViewBlueprint:space_origin")) or "").lstrip("/"))
             for _, e in sorted(latest.items()) if "ViewBlueprint:class_identifier" in e]
    tabs: list[str] = []
    for e in latest.values():
        if _mono(e.get("ContainerBlueprint:container_kind")) == _TABS_KIND:
            for child in e.get("ContainerBlueprint:contents") or []:
                tabs.append(str(_mono(latest.get(child, {}).get("ContainerBlueprint:display_name")) or child))
    return views, tabs


def _mono(value: Any) -> Any:
    """Blueprint components are stored as one-element lists."""
    return value[0] if isinstance(value, list) and len(value) == 1 else value
