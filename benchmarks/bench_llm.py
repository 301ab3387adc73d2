"""The LLM layer against the stub OpenAI-compatible server: calls, cache, throughput, overhead.

    PYTHONPATH=. python benchmarks/bench_llm.py            # ~25 s
    PYTHONPATH=. python benchmarks/bench_llm.py --quick    # ~12 s, fewer calls

Measures (goals from issue 5):
  1. model calls per episode (goal 2), and with many demos per task (the plan prompt is shared);
  2. model calls when the same episodes are planned again with the same cache (goal 0);
  3. throughput with 1 s server latency at concurrency 1 and 32 (goal >= 25 calls/s at 32);
  4. the planner's overhead per call: planner vs the bare HTTP client at zero latency, and the
     cost of an answer served from the cache.
The server is tests/llm_stub.py (real sockets on 127.0.0.1); it answers every prompt correctly.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from annotate.plan.llm.cache import ResponseCache  # noqa: E402
from annotate.plan.llm.http_client import OpenAIHTTPClient  # noqa: E402
from annotate.plan.llm.planner import LLMPlanner  # noqa: E402
from annotate.plan.llm.prompts import plan_prompt  # noqa: E402
from annotate.plan.llm.types import ChatRequest, Message  # noqa: E402
from annotate.plan.contract import PlanningInput  # noqa: E402
from llm_episodes import bowl_on_plate, events_fallback, open_drawer, soup_and_sauce  # noqa: E402
from llm_stub import EchoModel, StubServer  # noqa: E402

MODEL = "google/gemma-2-9b-it"


def episodes(n: int, demos_per_task: int = 1) -> list[PlanningInput]:
    makers = (bowl_on_plate, open_drawer, soup_and_sauce)
    out = []
    for i in range(n):
        task, demo = divmod(i, demos_per_task)
        base = makers[task % 3]()
        # Demos of one task share the instruction (hence the plan prompt) but not their motions.
        steps = base.steps[demo:]
        steps = [replace(s, step=k) for k, s in enumerate(steps)]
        out.append(replace(base, instruction=f"{base.instruction} (task {task})", steps=steps))
    return out


def planner(url: str, cache: Path | None, concurrency: int) -> LLMPlanner:
    client = OpenAIHTTPClient(url, MODEL, concurrency=concurrency, timeout=30, retries=2)
    return LLMPlanner(client, ResponseCache(cache) if cache else None, events_fallback)


def table(title: str, header: list[str], rows: list[list[str]]) -> None:
    print(f"\n### {title}\n")
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join("---" for _ in header) + "|")
    for r in rows:
        print("| " + " | ".join(r) + " |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer calls (for a smoke run)")
    args = ap.parse_args()
    n_eps = 32 if args.quick else 64
    serial_eps = 3 if args.quick else 5
    overhead_calls = 100 if args.quick else 300
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs; python {sys.version.split()[0]}")

    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)

        # 1 + 2: calls per episode, and on a rerun.
        rows = []
        with StubServer(EchoModel()) as srv:
            for label, eps in (("distinct tasks", episodes(n_eps)), ("8 demos per task", episodes(n_eps, 8))):
                cache = tmp / label.replace(" ", "-")
                p = planner(srv.url, cache, 32)
                before = srv.chat_calls
                plans = p.plan_many(eps)
                first = srv.chat_calls - before
                llm = sum(1 for x in plans if not isinstance(x, Exception) and x.source == "llm")
                before = srv.chat_calls
                again = planner(srv.url, cache, 32)
                again_plans = again.plan_many(eps)
                rerun = srv.chat_calls - before
                p.close()
                again.close()
                assert again_plans == plans
                rows.append([label, str(len(eps)), f"{llm}/{len(eps)}", str(first), f"{first / len(eps):.2f}",
                             str(rerun), str(again.stats.cache_hits)])
        table("Model calls (goal: 2 per episode, 0 on a rerun)",
              ["episodes", "n", "labelled by LLM", "calls", "calls / episode", "calls on rerun", "cache hits on rerun"], rows)

        # 3: throughput at 1 s latency.
        rows = []
        results = {}
        with StubServer(EchoModel(), latency=1.0) as srv:
            for concurrency, n in ((1, serial_eps), (32, n_eps)):
                p = planner(srv.url, None, concurrency)
                eps = episodes(n)
                start = time.perf_counter()
                p.plan_many(eps)
                wall = time.perf_counter() - start
                p.close()
                calls = p.stats.model_calls
                results[concurrency] = calls / wall
                rows.append([str(concurrency), str(n), str(calls), f"{wall:.2f}", f"{calls / wall:.2f}",
                             f"{results[concurrency] / results[1]:.1f}x"])
        table("Throughput, stub server with 1 s latency (goal: >= 25 calls/s at 32)",
              ["concurrency", "episodes", "calls", "wall s", "calls/s", "vs concurrency 1"], rows)

        # 4: overhead per call at zero latency.
        rows = []
        with StubServer(EchoModel()) as srv:
            client = OpenAIHTTPClient(srv.url, MODEL, concurrency=1)
            prompt = plan_prompt(bowl_on_plate(), structured=True)
            requests = [ChatRequest((Message("user", prompt + f" #{k}"),)) for k in range(overhead_calls)]
            start = time.perf_counter()
            for req in requests:
                list(client.complete([req]))
            bare = (time.perf_counter() - start) / overhead_calls
            eps = episodes(overhead_calls // 2)
            p = planner(srv.url, tmp / "overhead", 1)
            start = time.perf_counter()
            for inp in eps:  # one episode at a time: two sequential calls each
                p.plan(inp)
            planned = (time.perf_counter() - start) / p.stats.model_calls
            cached = planner(srv.url, tmp / "overhead", 1)
            start = time.perf_counter()
            for inp in eps:
                cached.plan(inp)
            from_cache = (time.perf_counter() - start) / cached.stats.cache_hits
            for c in (client, p, cached):
                c.close()
        rows.append(["bare HTTP client (no prompts, no parsing)", f"{bare * 1e3:.2f}", "1.00x"])
        rows.append(["planner: render + HTTP + parse + validate + cache write", f"{planned * 1e3:.2f}", f"{planned / bare:.2f}x"])
        rows.append(["planner, answer from the cache (rerun)", f"{from_cache * 1e3:.2f}", f"{from_cache / bare:.2f}x"])
        rows.append(["planner overhead per call (planner - bare)", f"{(planned - bare) * 1e3:.2f}", ""])
        table(f"Per-call cost, stub at 0 latency, concurrency 1 ({overhead_calls} calls)",
              ["what", "ms / call", "vs bare client"], rows)
    print(f"\nload average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
