"""Which gripper reading means open and which closed, inferred from the recordings themselves.

Why: rigs disagree. An xArm logs 850 open .. 0 closed, many LeRobot sets 0 open .. 1 closed,
others 1 open .. 0 closed. With the wrong polarity every episode "reads closed for the whole
episode" and the whole set is rejected, so asking a new user to find two flags first is a trap.
Demonstrations start with the gripper open and close on the object: per episode, where the first
readings sit against the extremes the episode reaches says which end is open. One episode can
start late with the object already held, so the whole dataset votes and a polarity must win by a
margin; what stays ambiguous is a usage error that names the flags.

The range is robust to sensor spikes: per episode, the 1st / 99th percentile stands for its
extremes. The open end is the median over the episodes of the level they rest at near their open
extreme (a gripper opens to the same reading every time); the closed end is the outermost closed-side extreme (a
gripper closes to the object's width, and fully only on a failed grasp), so no honest episode
leaves the range. The inference reads the listed episodes, not the --demos subset, so the
values, and with them the run's fingerprint, are the same for any subset; past SAMPLE episodes it
reads SAMPLE of them spread evenly over the listing (the same ones for any subset and any worker
count), so a 300,000-episode dataset does not cost 300,000 reads before `--demos 2` starts.

Every read runs where the episodes run (`Listing.scan`: the run's executor, under the workers'
`--max-worker-mb`), never unbounded in the driver: a small file that decodes to gigabytes, or
one that cannot be read at all, costs only its vote, and is rejected with its reason when
annotated. Only the few numbers of `EpisodeGripper` come back.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from collections.abc import Sequence
from typing import Any, Callable

import numpy as np

from annotate.episode import EpisodeRef
from annotate.sources.base import Scan, in_process

START_ROWS = 10  # "the first readings": their median is where the episode starts
PERCENTILE = 1.0  # per-episode extremes, robust to a few spikes
START_SIDE = 0.25  # the start must lie in this outer share of the episode's span to vote
MIN_SPAN = 0.10  # episodes moving less than this share of the median span do not vote
PLATEAU = 0.10  # readings this share of the span from an extreme rest at that end
MARGIN = 2.0  # the winning polarity needs this many times the other's votes
SAMPLE = 256  # episodes read at most (evenly spread over the listing)
FLAGS = "--gripper-open-value / --gripper-closed-value"


class AmbiguousGripper(ValueError):
    """The data does not say which reading is open; the message says what was seen and what to pass."""


@dataclass(frozen=True)
class EpisodeGripper:
    """One episode's gripper summary: where it starts and the extremes it reaches."""

    start: float
    low: float
    high: float
    low_level: float  # the median reading near each extreme: the plateau a gripper rests at
    high_level: float

    @classmethod
    def of(cls, readings: np.ndarray) -> "EpisodeGripper":
        g = np.asarray(readings, dtype=np.float64)
        low, high = (float(v) for v in np.percentile(g, [PERCENTILE, 100.0 - PERCENTILE]))
        band = PLATEAU * (high - low)
        low_level = float(np.median(g[g <= low + band])) if (g <= low + band).any() else low
        high_level = float(np.median(g[g >= high - band])) if (g >= high - band).any() else high
        return cls(float(np.median(g[:START_ROWS])), low, high, low_level, high_level)

    @property
    def span(self) -> float:
        return self.high - self.low


@dataclass(frozen=True)
class GripperRange:
    open_value: float
    closed_value: float
    episodes: int  # episodes read
    agree: int  # episodes that start at the open end
    disagree: int  # episodes that start at the closed end
    undecided: int  # episodes that barely move or start mid-range


def _vote(ep: EpisodeGripper, min_span: float) -> int:
    """+1: starts at the high end (high = open); -1: starts at the low end; 0: no vote."""
    if ep.span <= 0 or ep.span < min_span:
        return 0
    if ep.high - ep.start <= START_SIDE * ep.span:
        return 1
    if ep.start - ep.low <= START_SIDE * ep.span:
        return -1
    return 0


def _tidy(value: float, span: float) -> float:
    """Rounded to the decimal step nearest 1% of the span (0.01 for a 0..1 gripper, 10 for
    0..850; at most 3.2% of it, so the rounding stays inside the 5% slack the range check
    allows): readable in the summary and in the metadata."""
    if span <= 0:
        return float(f"{value:.4g}")
    step = 10.0 ** np.round(np.log10(span / 100.0))
    return float(f"{round(value / step) * step:.12g}") + 0.0  # + 0.0: no "-0"


def infer_range(episodes: list[EpisodeGripper], open_value: float | None = None,
                closed_value: float | None = None) -> GripperRange:
    """The open / closed readings the episodes imply; a given value replaces its end.
    AmbiguousGripper when no polarity wins by MARGIN."""
    if not episodes:
        raise AmbiguousGripper(f"no episode could be read to infer the gripper's open and closed readings; pass {FLAGS}")
    spans = [e.span for e in episodes if e.span > 0]
    min_span = MIN_SPAN * float(np.median(spans)) if spans else 0.0
    votes = [_vote(e, min_span) for e in episodes]
    high_open, low_open = votes.count(1), votes.count(-1)
    undecided = votes.count(0)
    if high_open >= max(1.0, MARGIN * low_open):
        sign = 1
    elif low_open >= max(1.0, MARGIN * high_open):
        sign = -1
    else:
        raise AmbiguousGripper(
            f"cannot tell which gripper reading is open from {len(episodes)} episodes: {high_open} start at their highest "
            f"reading, {low_open} at their lowest, {undecided} undecided (barely moving or starting mid-range); "
            f"pass {FLAGS} (the readings when fully open and fully closed)")
    winners = [e for e, v in zip(episodes, votes) if v == sign]
    if sign == 1:
        inferred_open = float(np.median([e.high_level for e in winners]))
        inferred_closed = min(e.low for e in winners)
    else:
        inferred_open = float(np.median([e.low_level for e in winners]))
        inferred_closed = max(e.high for e in winners)
    span = abs(inferred_open - inferred_closed)
    inferred_open, inferred_closed = _tidy(inferred_open, span), _tidy(inferred_closed, span)
    o = inferred_open if open_value is None else open_value
    c = inferred_closed if closed_value is None else closed_value
    if (o - c) * sign <= 0:
        given = "--gripper-open-value" if open_value is not None else "--gripper-closed-value"
        raise AmbiguousGripper(
            f"{given} {open_value if open_value is not None else closed_value:g} contradicts the data "
            f"(inferred {inferred_open:g} = open, {inferred_closed:g} = closed); pass both of {FLAGS}")
    return GripperRange(o, c, len(episodes), len(winners), low_open if sign == 1 else high_open, undecided)


def describe(found: GripperRange, column: str) -> str:
    """The line the command prints, so a user sees (and can override) what was assumed."""
    others = []
    if found.disagree:
        others.append(f"{found.disagree} start closed")
    if found.undecided:
        others.append(f"{found.undecided} undecided")
    tail = f"; {', '.join(others)}" if others else ""
    return (f"gripper: inferred {found.open_value:g} = open, {found.closed_value:g} = closed from {found.episodes} episodes "
            f"({found.agree} start open{tail}; gripper column {column}); override with {FLAGS}")


def sample(refs: Sequence[EpisodeRef], most: int = SAMPLE) -> list[EpisodeRef]:
    """At most `most` refs, evenly spread over the listing order (all of them when fewer)."""
    n = len(refs)
    if n <= most:
        return list(refs)
    return [refs[i * n // most] for i in range(most)]


def episode_summary(ref: EpisodeRef, read: Callable[[EpisodeRef], np.ndarray]) -> EpisodeGripper | None:
    """One episode's summary, or None when it cannot be read (a unit of work for the executor:
    module-level, and it never raises, so a bad episode costs its vote only). `read(ref)` is the
    episode's raw gripper column (a picklable callable: it travels to the workers)."""
    try:
        readings = read(ref)
        return EpisodeGripper.of(readings) if len(readings) else None
    except Exception:  # EpisodeError, MemoryError past the worker's limit, or an input no reader
        return None    # foresaw: the episode's annotation rejects it with the reason


def resolve(options: Any, refs: list[EpisodeRef], read: Callable[[EpisodeRef], np.ndarray],
            scan: Scan | None = None) -> tuple[Any, str | None]:
    """The teleop options (a dataclass with gripper_open_value, gripper_closed_value and
    columns.gripper) with both gripper values set, and the line to print when any was inferred;
    `read(ref)` is one episode's raw gripper column. Both flags given: nothing is read.
    `scan(fn, refs, value)` runs `fn(ref, value)` per ref and returns the results in ref order
    (the run's executor, under the workers' limits; in this process when None)."""
    if options.gripper_open_value is not None and options.gripper_closed_value is not None:
        return options, None
    summaries = (scan or in_process)(episode_summary, sample(refs), read)
    episodes = [e for e in summaries if e is not None]
    unread = len(summaries) - len(episodes)
    if not episodes and unread:
        # Every episode is unreadable and will be rejected with its own reason; no value matters.
        o = options.gripper_open_value
        c = options.gripper_closed_value
        o = o if o is not None else (c + 1.0 if c is not None else 1.0)
        return replace(options, gripper_open_value=o, gripper_closed_value=c if c is not None else o - 1.0), None
    found = infer_range(episodes, options.gripper_open_value, options.gripper_closed_value)
    return (replace(options, gripper_open_value=found.open_value, gripper_closed_value=found.closed_value),
            describe(found, options.columns.gripper[0]))
