"""What keeps the workers busy: slots refilled before the driver writes, executors opened (and their
workers warmed) before listing, Ray tasks sized so that each worker gets several."""

from __future__ import annotations

from annotate.executors.base import Context, chunk_size, map_unordered, warm
from conftest import invoke


class _Recording:
    """Runs chunks at once, records every submit and every result handed out, in one timeline."""

    kind, workers, window = "fake", 2, 2

    def __init__(self) -> None:
        self.timeline: list[str] = []
        self.submitted: list[list[int]] = []

    def submit(self, fn, items, ctx):  # noqa: ANN001
        self.submitted.append(list(items))
        self.timeline.append(f"submit {items}")
        return len(self.submitted) - 1

    def wait(self, handles):  # noqa: ANN001
        h = min(handles)
        return [(h, [i * 10 for i in self.submitted[h]])]


def test_a_freed_slot_gets_its_next_chunk_before_the_caller_sees_the_result():
    ex = _Recording()
    for i, result in map_unordered(ex, None, [0, 1, 2, 3], Context("t", None), chunk=1, window=2):  # type: ignore[arg-type]
        ex.timeline.append(f"result {i}")
    # item 0's slot is refilled with item 2 before the caller (the in-order writer) sees item 0
    assert ex.timeline[:4] == ["submit [0]", "submit [1]", "submit [2]", "result 0"]
    assert sorted(t for t in ex.timeline if t.startswith("result")) == [f"result {i}" for i in range(4)]


def test_tasks_grow_larger_only_when_there_are_many():
    assert chunk_size(120, 2) == 3  # 16 tasks per worker: the tail balances
    assert chunk_size(6, 2) == 1
    assert chunk_size(100_000, 2) == 32  # many items: fewer round trips, each of which idles a worker


def test_warm_up_imports_what_the_workers_need():
    import sys

    sys.modules.pop("colorsys", None)
    assert warm(["colorsys"]) > 0 and "colorsys" in sys.modules


def test_the_executor_is_open_and_warming_while_the_input_is_listed(clevr_input, tmp_path, runner, monkeypatch):
    from annotate.commands import common
    from annotate.sources import get_source

    opened: list = []
    make = common.open_executor

    def open_executor(*a, **k):  # type: ignore[no-untyped-def]
        opened.append(make(*a, **k))
        return opened[-1]

    source_type = type(get_source("clevrskills"))
    listing = source_type.list_episodes
    open_while_listing: list[bool] = []

    def list_episodes(self, *a, **k):  # type: ignore[no-untyped-def]
        open_while_listing.append(opened[-1].is_open)
        return listing(self, *a, **k)

    monkeypatch.setattr(common, "open_executor", open_executor)
    monkeypatch.setattr(source_type, "list_episodes", list_episodes)
    res = invoke(runner, "clevrskills", "--input", clevr_input, "--out", tmp_path / "o", "--workers", "2",
                 "--images", "none", "--quiet")
    assert res.exit_code == 0, res.output
    assert open_while_listing == [True] and len(opened) == 1  # one executor: the run used the open one
    assert not opened[0].is_open  # and the command closed it
