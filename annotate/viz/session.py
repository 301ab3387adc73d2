"""One `annotate view` request: which dataset and episodes, their layout, and writing them out.

The recording is built the same way whatever the sink (file, native viewer, web viewer), so what
`--save` writes and the tests read back is what a researcher sees on screen.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb

from annotate.viz.blueprint import view_blueprint
from annotate.viz.columns import ViewColumns, view_columns
from annotate.viz.dataset import ViewDataset, describe_indices, open_dataset
from annotate.viz.record import LoggedEpisode, log_episode
from annotate.viz.selection import parse_episode_specs

APPLICATION_ID = "hyt-annotate"


@dataclass
class ViewPlan:
    dataset: ViewDataset
    indices: list[int]
    columns: ViewColumns

    @property
    def blueprint(self) -> rrb.Blueprint:
        return view_blueprint(self.indices, self.columns, self.dataset.episodes)

    @property
    def recording_name(self) -> str:
        return f"{self.dataset.name}: {describe_indices(sorted(self.indices))}"

    @property
    def frames(self) -> int:
        return sum(self.dataset.episodes[i].length for i in self.indices)

    def write(self, rec: rr.RecordingStream) -> list[LoggedEpisode]:
        """Log every selected episode into `rec`, one at a time (only one is in memory)."""
        return [log_episode(rec, self.dataset.read_episode(i), self.dataset.episodes[i], self.columns, self.dataset.fps)
                for i in self.indices]


def plan_view(root: str | Path, episode_specs: list[str]) -> ViewPlan:
    """Open the dataset and resolve `--episode` against it (raises ViewError with a fix)."""
    dataset = open_dataset(root)
    indices = parse_episode_specs(episode_specs, sorted(dataset.episodes))
    return ViewPlan(dataset=dataset, indices=indices, columns=view_columns(dataset))


def save_rrd(plan: ViewPlan, path: Path) -> list[LoggedEpisode]:
    """Write the recording, with its blueprint, to an .rrd file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(APPLICATION_ID)
    rec.save(str(path), default_blueprint=plan.blueprint)
    rec.send_recording_name(plan.recording_name)
    logged = plan.write(rec)
    rec.flush()
    rec.disconnect()
    return logged
