"""Which robot made the demos: the name a dataset's `robot_type` carries.

Why: `annotate clevrskills generate` records its demos with a Panda carrying a stick tool and a
suction cup (`hyt_panda_stick`), not ClevrSkills' xArm 6 with a vacuum gripper; a dataset of them
that says `xarm6_vacuum` misleads whoever trains on it or mixes it with real ClevrSkills data. The
generator names its robot in every episode's ep_info.json (`generator.robot`); ClevrSkills' own
demos carry no such marker, so an episode without one is ClevrSkills' robot.

robot_type is one string per dataset: all selected episodes' robots, distinct, sorted, joined by
"," (a mixed dataset says so rather than naming one of them).
"""

from __future__ import annotations

import re
from typing import Any

from annotate import safe_io
from annotate.episode import EpisodeError, EpisodeRef
from annotate.formats import clevrskills as native
from annotate.sources.base import Scan, in_process

CLEVRSKILLS_ROBOT = "xarm6_vacuum"
# A robot name is an identifier, never free text from the file: anything else counts as no marker.
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


def episode_robot(ref: EpisodeRef, _ctx: Any = None) -> str:
    """The robot one demo names in its ep_info.json, else ClevrSkills' (also for an unreadable
    file: that episode is rejected with the reason when it is annotated, and names nothing).
    A scan task: may run on a worker."""
    try:
        ep_info = safe_io.load_json(ref.path / native.EP_INFO, ref.path)
    except (EpisodeError, safe_io.InputFileError):
        return CLEVRSKILLS_ROBOT
    generator = ep_info.get("generator")
    robot = generator.get("robot") if isinstance(generator, dict) else None
    return robot if isinstance(robot, str) and _NAME.fullmatch(robot) else CLEVRSKILLS_ROBOT


def robot_type(selected: list[EpisodeRef], scan: Scan | None = None) -> str:
    """The dataset's robot_type from the selected demos (ClevrSkills' robot when there are none);
    `scan`: where each demo's ep_info.json is read (as in objects.dataset_objects)."""
    robots = (scan or in_process)(episode_robot, selected, None)
    names = sorted({robot for robot in robots if robot is not None}) or [CLEVRSKILLS_ROBOT]
    return ",".join(names)
