"""Peak memory and time of `annotate clevrskills` on memory / time bombs (issue 11, part 2).

For each bomb kind of tests/hostile/helpers_bombs.py: one good episode beside one bombed one,
annotated by the real CLI in a child process with 2 workers; prints exit code, peak RSS of the
run and its workers (getrusage RUSAGE_CHILDREN, the largest process), seconds, and the reason
the manifest gives. The first row is the same two episodes, both good.
Run: .venv/bin/python benchmarks/bench_hostile.py
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "hostile"))

from annotate.synth import clevrskills_kinematic as kinematic  # noqa: E402
from helpers_bombs import CLEVR_BOMBS, run_cli_measured  # noqa: E402


def main() -> None:
    with tempfile.TemporaryDirectory(prefix="hyt-bench-hostile-") as tmp:
        tmp = Path(tmp)
        kinematic.write_dataset(tmp / "src", {"place-on-top": {2: 2}}, seed=3, video_size=64)
        episodes = sorted(p for p in (tmp / "src").rglob("traj_*") if p.is_dir())
        rows = []
        for name, bomb in [("(none: both good)", None), *CLEVR_BOMBS.items()]:
            case = tmp / name.strip("()").replace(" ", "_").replace(":", "")
            shutil.copytree(episodes[0], case / "in" / "good" / episodes[0].name)
            bad = case / "in" / "bad" / episodes[1].name
            shutil.copytree(episodes[1], bad)
            rel = bomb(bad) if bomb else "-"
            res = run_cli_measured(["clevrskills", "--input", case / "in", "--out", case / "out", "--workers", "2",
                                    "--image-size", "32", "--quiet"], cwd=ROOT)
            manifest = json.loads((case / "out" / "meta" / "manifest.json").read_text())
            reason = manifest["rejects"][0]["reason"] if manifest["rejects"] else "-"
            on_disk = sum(f.stat().st_size for f in (bad / rel).rglob("*")) if (bad / rel).is_dir() else \
                (bad / rel).stat().st_size if bomb else 0
            rows.append((name, on_disk, res["code"], res["peak_mb"], res["seconds"], manifest["counts"]["annotated"], reason))
        print(f"{'bomb':<20} {'file B':>9} {'exit':>4} {'peak MB':>8} {'s':>6} {'good ok':>7}  reason")
        for name, size, code, peak, secs, ok, reason in rows:
            print(f"{name:<20} {size:>9,} {code:>4} {peak:>8.0f} {secs:>6.1f} {ok:>7}  {reason[:110]}")


if __name__ == "__main__":
    main()
