"""The viewer layout: one tab per episode, each arranged the same way, nothing to drag by hand.

Left: what the robot sees (camera with boxes and gripper pixel) above what it is told and thinks
(the thought, the task prompt, every other label). Right: what it does (the end-effector path in
3D with the motion arrow, gripper / suction scalars, the subtask tracks). Tabs make several
episodes selectable in one recording; each tab's views are rooted at that episode's entities, so
episodes never bleed into each other's panels.
"""

from __future__ import annotations

import rerun.blueprint as rrb

import numpy as np

from annotate.viz.columns import ViewColumns
from annotate.viz.dataset import EpisodeMeta
from annotate.viz.record import TIMELINE, episode_path


def fitted_eye(meta: EpisodeMeta | None, columns: ViewColumns) -> rrb.EyeControls3D | None:
    """A camera that sees the whole path and the robot base (where the world axes are), from
    behind and above the robot, from the episode's state bounds in meta/episodes."""
    if meta is None or meta.state_min is None or meta.state_max is None or columns.ee_xyz is None:
        return None
    idx = list(columns.ee_xyz)
    if max(idx) >= min(len(meta.state_min), len(meta.state_max)):
        return None
    lo = np.minimum(np.array([meta.state_min[i] for i in idx]), 0.0)
    hi = np.maximum(np.array([meta.state_max[i] for i in idx]), 0.0)
    center = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 0.05)
    direction = np.array([-1.0, 0.6, 0.8]) / np.linalg.norm([-1.0, 0.6, 0.8])
    return rrb.EyeControls3D(position=(center + direction * radius * 2.6).tolist(), look_target=center.tolist(),
                             eye_up=[0.0, 0.0, 1.0])


def episode_layout(index: int, columns: ViewColumns, meta: EpisodeMeta | None = None) -> rrb.Container:
    root = episode_path(index)
    texts = [
        rrb.TextDocumentView(origin=f"{root}/thought", name="thought"),
        rrb.TextDocumentView(origin=f"{root}/task", name="task prompt"),
        rrb.TextDocumentView(origin=f"{root}/labels", name="labels"),
    ]
    if columns.camera is not None:
        left = rrb.Vertical(rrb.Spatial2DView(origin=f"{root}/camera", name="camera"), *texts,
                            row_shares=[3, 1.5, 0.8, 1.7])
    else:
        left = rrb.Vertical(*texts, row_shares=[2, 1, 2])
    right_views: list[rrb.View] = []
    shares: list[float] = []
    if columns.ee_xyz is not None:
        right_views.append(rrb.Spatial3DView(origin=f"{root}/world", name="end effector (world: forward, left, up)",
                                             eye_controls=fitted_eye(meta, columns)))
        shares.append(3)
    if columns.gripper_scalars or columns.gripper_columns:
        right_views.append(rrb.TimeSeriesView(origin=f"{root}/gripper", name="gripper"))
        shares.append(1.2)
    right_views.append(rrb.StateTimelineView(origin=root, contents=[f"{root}/subtask", f"{root}/subtask_kind"],
                                             name="subtasks"))
    shares.append(1.2)
    right = rrb.Vertical(*right_views, row_shares=shares)
    return rrb.Horizontal(left, right, column_shares=[1, 1], name=f"episode {index}")


def view_blueprint(indices: list[int], columns: ViewColumns,
                   episodes: dict[int, EpisodeMeta] | None = None) -> rrb.Blueprint:
    """Tabs of episodes (the first one active), the frame timeline, side panels out of the way."""
    tabs = rrb.Tabs(*[episode_layout(i, columns, (episodes or {}).get(i)) for i in indices], active_tab=0)
    return rrb.Blueprint(
        tabs,
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE),
        auto_layout=False,
        auto_views=False,
    )
