"""Imports flow one way: no cycle between sim/ and sources/, plan/ (and plan/llm/) import no
source, and nothing shared imports a source's folder except the registry (and tests).

A static check of the import statements (top level and inside functions), so it needs no
simulator and catches lazy imports too."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "annotate"


def _edges(folder: str) -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for path in sorted((ROOT / folder).rglob("*.py")):
        mod = ".".join(("annotate", *path.relative_to(ROOT).with_suffix("").parts))
        names: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module)
                names.update(f"{node.module}.{a.name}" for a in node.names)
            elif isinstance(node, ast.Import):
                names.update(a.name for a in node.names)
        out[mod] = {n for n in names if n.startswith("annotate.")}
    return out


_REGISTRY_API = {f"annotate.sources.{n}" for n in ("get_source", "load_command", "REGISTRY", "UnknownSource", "Entry")}


def _offenders(folder: str, forbidden: str) -> list[str]:
    return [f"{m} -> {n}" for m, ns in _edges(folder).items() for n in sorted(ns) if n.startswith(forbidden)]


def test_plan_and_llm_import_no_source():
    assert _offenders("plan", "annotate.sources") == []


def test_sim_and_synth_import_no_source_reader():
    # sim/ and synth/ share formats/ and plan/ with the readers; only the LIBERO reader imports
    # sim.libero (its runtime replay), so no cycle runs between sim/ and sources/.
    assert _offenders("sim", "annotate.sources") + _offenders("synth", "annotate.sources") == []


def test_shared_layers_import_no_source_folder():
    # Shared code may use the registry (annotate.sources) and the contract (sources.base), never
    # a source's own modules: that is what lets a new source be one folder and one registry line.
    for folder in ("formats", "labels", "plan", "thoughts", "shards"):
        bad = [e for e in _offenders(folder, "annotate.sources.")
               if not e.split(" -> ")[1].startswith("annotate.sources.base") and e.split(" -> ")[1] not in _REGISTRY_API]
        assert bad == [], folder


def test_leaf_modules_import_in_a_fresh_interpreter():
    import subprocess
    import sys

    mods = ["annotate.plan.llm.planner", "annotate.sources.base", "annotate.sources", "annotate.subset",
            "annotate.shards.validate", "annotate.formats.clevrskills", "annotate.sim.maniskill.tasks",
            "annotate.synth.clevrskills_kinematic", "annotate.sources.libero.stages", "annotate.fingerprint"]
    env = {**__import__("os").environ, "PYTHONPATH": str(ROOT.parent)}
    for m in mods:
        r = subprocess.run([sys.executable, "-c", f"import {m}"], cwd=ROOT.parent, env=env, capture_output=True, text=True)
        assert r.returncode == 0, (m, r.stderr[-2000:])
