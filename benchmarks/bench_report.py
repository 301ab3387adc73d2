"""`annotate report`: time and page size for the bundled samples and for 300 episodes.

    PYTHONPATH=. python benchmarks/bench_report.py                 # bundled ClevrSkills + teleop, 300 kinematic
    PYTHONPATH=. python benchmarks/bench_report.py --episodes 300 --draw 0   # draw all 300 too

The 300 episodes are kinematic ClevrSkills demos (annotate/synth/clevrskills_kinematic.py,
paper composition, labels only) annotated with `--images none`; --draw caps the per-episode
sections as `annotate report --episodes` does (default 100; 0 = all).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from typer.testing import CliRunner  # noqa: E402

from annotate.report.build import write_report  # noqa: E402
from annotate.synth import clevrskills_kinematic as kinematic  # noqa: E402
from cli import app  # noqa: E402


def annotate(*args: str) -> None:
    result = CliRunner().invoke(app, [*args, "--quiet", "--workers", "2"], catch_exceptions=False)
    assert result.exit_code in (0, 3), result.output


def row(name: str, dataset: Path, out: Path, draw: int | None) -> None:
    start = time.perf_counter()
    r = write_report(dataset, out, episodes=draw)
    wall = time.perf_counter() - start
    flags: dict[str, int] = {}
    for f in r.flags:
        flags[f.check] = flags.get(f.check, 0) + 1
    print(f"{name:34s} {r.episodes:8d} {r.drawn:6d} {r.bytes / 1e6:8.2f} {wall:8.1f} {wall / max(r.drawn, 1):9.2f}  "
          f"{', '.join(f'{k} x{v}' for k, v in sorted(flags.items())) or '-'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--draw", type=int, default=100, help="per-episode sections (0 = all)")
    args = ap.parse_args()
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} CPUs\n")
    with tempfile.TemporaryDirectory(prefix="bench-report-") as tmp:
        root = Path(tmp)
        annotate("clevrskills", "--out", str(root / "cs"))
        annotate("teleop", "--out", str(root / "teleop"))
        per_group = args.episodes // 3
        comp = {g: {2: per_group // 4, 3: per_group - 2 * (per_group // 4), 4: per_group // 4}
                for g in ("place-next-to", "place-on-top", "stack-tower")}
        t0 = time.perf_counter()
        kinematic.write_dataset(root / "kin_in", comp, seed=0, video_size=None)
        made = time.perf_counter() - t0
        t0 = time.perf_counter()
        annotate("clevrskills", "--input", str(root / "kin_in"), "--out", str(root / "kin"), "--images", "none")
        print(f"{sum(sum(c.values()) for c in comp.values())} kinematic episodes written in {made:.1f} s, "
              f"annotated in {time.perf_counter() - t0:.1f} s\n")
        print(f"{'dataset':34s} {'episodes':>8s} {'drawn':>6s} {'MB':>8s} {'s':>8s} {'s/drawn':>9s}  flags")
        row("bundled ClevrSkills (images)", root / "cs", root / "cs.html", None)
        row("bundled teleop lerobot_v3", root / "teleop" / "lerobot_v3", root / "t3.html", None)
        row("bundled teleop plain", root / "teleop" / "plain", root / "tp.html", None)
        row("kinematic ClevrSkills, labels only", root / "kin", root / "kin.html", args.draw or None)


if __name__ == "__main__":
    main()
