"""`--episode` specs: indices, inclusive ranges, lists, and errors that name what exists."""

from __future__ import annotations

import pytest

from annotate.viz.dataset import ViewError, describe_indices
from annotate.viz.selection import parse_episode_specs

AVAILABLE = list(range(0, 30))


def test_single_range_and_list_keep_first_named_order_without_repeats() -> None:
    assert parse_episode_specs(["12"], AVAILABLE) == [12]
    assert parse_episode_specs(["10-13"], AVAILABLE) == [10, 11, 12, 13]
    assert parse_episode_specs(["5", "3,5", "2-4"], AVAILABLE) == [5, 3, 2, 4]
    assert parse_episode_specs([" 7 - 8 "], AVAILABLE) == [7, 8]


def test_no_spec_means_the_first_episode() -> None:
    assert parse_episode_specs([], [4, 9, 2]) == [2]


@pytest.mark.parametrize(("spec", "message"), [
    ("31", "episode 31 not in the dataset; it has episodes 0-29"),
    ("28-33", "4 of episodes 28-33 not in the dataset; it has episodes 0-29"),
    ("9-3", "the range ends before it starts; write 3-9"),
    ("twelve", "is not an episode index or range"),
    ("-3", "is not an episode index or range"),
])
def test_bad_specs_say_what_to_write(spec: str, message: str) -> None:
    with pytest.raises(ViewError, match=message):
        parse_episode_specs([spec], AVAILABLE)


def test_describe_indices_compresses_runs() -> None:
    assert describe_indices([0, 1, 2, 5, 7, 8]) == "episodes 0-2, 5, 7-8"
    assert describe_indices([4]) == "episode 4"
    assert describe_indices([]) == "no episodes"
