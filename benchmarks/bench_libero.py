"""LIBERO labels: quality against the scripted demos' ground truth per layout, and replay cost per step.

    PYTHONPATH=. python benchmarks/bench_libero.py                       # the bundled sample
    PYTHONPATH=. python benchmarks/bench_libero.py --generate 2          # + 2 fresh demos per layout
    PYTHONPATH=. python benchmarks/bench_libero.py --input demos/ --speed-steps 60

Quality (every demo with a <task>_demo.phases.json beside its file, as `annotate libero
generate` writes them), one table per layout: obs_after_action (LIBERO's original release,
`--variant original`) and obs_before_action (OpenVLA's files, `--variant openvla`). The layout
each demo was detected as is checked against the one its generator wrote:
  - subtask start error, steps: |planned start - scripted start| per subtask (goal <= 3)
  - box IoU against the simulator truth recorded live at generation (goal >= 0.9), for the
    segmentation boxes (default) and the projected geom boxes (--boxes projection)
  - gripper pixel error, px: our [u, v] against robosuite's own projection of the grip site
Speed (one task's scene, the first demo's states): per-step cost of state set, segmentation
render, box extraction, against a bare segmentation render (goal <= 1.5x).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from annotate.scores import iou  # noqa: E402  (the report scores with the same function)
from annotate.resources import resource_dir  # noqa: E402
from annotate.formats import libero_hdf5 as hdf5  # noqa: E402
from annotate.sources.libero import source, tasks
from annotate.sources.libero.orientation import Orientation, orient_boxes  # noqa: E402


def demos_with_truth(root: Path) -> list[tuple[Path, str, dict]]:
    out = []
    for phases in sorted(root.rglob("*_demo.phases.json")):
        file = phases.with_name(phases.name.replace(".phases.json", ".hdf5"))
        doc = json.loads(phases.read_text())
        for key, demo in doc["demos"].items():
            out.append((file, key, demo))
    return out


METRICS = ("start_err", "iou_seg", "iou_proj", "px_err", "subtask_count_ok", "by_kind", "layout_ok")


def quality(root: Path, orientation: Orientation) -> dict[str, dict[str, list]]:
    """Per layout (as the generator wrote it), the label errors of every demo with truth."""
    refs, rejects, _ = source.list_episodes(root)
    if rejects:
        raise SystemExit(f"listing rejected: {rejects}")
    by_key = {(r.path, r.key.rsplit("/", 1)[-1]): r for r in refs}
    by_layout: dict[str, dict[str, list]] = {}
    for file, key, truth_doc in demos_with_truth(root):
        ref = by_key[(file, key)]
        size = hdf5.open_file(file).image_size or 128
        truth = truth_doc["truth"]
        layout = truth.get("frames_show", "obs_before_action")
        m = by_layout.setdefault(layout, {k: [] for k in METRICS})
        for mode in ("segmentation", "projection"):
            opts = source.LiberoOptions(images="none", orientation=orientation, boxes=mode, image_size=size)
            ep = source.annotate_episode(ref, opts)
            m["layout_ok"].append(float(ep.episode["libero_alignment"] == layout))
            want = orient_boxes(np.array(truth["boxes"]), size, orientation)
            vis = np.array(truth["visible"], dtype=bool)
            objs = truth["objects"]
            ious = []
            for t, row in enumerate(map(json.loads, ep.columns["visible_objects_json"])):
                got = {b["name"]: np.array(b["bbox"]) for b in row}
                for k, name in enumerate(objs):
                    if vis[t, k]:
                        ious.append(float(iou(got[name], want[t, k])) if name in got else 0.0)
            m["iou_seg" if mode == "segmentation" else "iou_proj"].append(float(np.mean(ious)))
            if mode == "segmentation":
                planned = [s.start for s in ep.segments]
                gt = [s["start"] for s in truth_doc["subtasks"]]
                m["subtask_count_ok"].append(float(len(planned) == len(gt)))
                m["start_err"] += [abs(a - b) for a, b in zip(planned, gt)]
                m["by_kind"] += [(s["kind"], abs(a - s["start"])) for a, s in zip(planned, truth_doc["subtasks"])]
                rs = np.array(truth["gripper_pixel_robosuite"])  # upright (row, col)
                if orientation is Orientation.openvla:
                    want_px = np.stack([size - 1 - rs[:, 1], rs[:, 0]], axis=1)
                elif orientation is Orientation.upright:
                    want_px = rs[:, ::-1]
                else:
                    want_px = np.stack([rs[:, 1], size - 1 - rs[:, 0]], axis=1)
                m["px_err"] += np.linalg.norm(np.asarray(ep.columns["gripper_pixel"]) - want_px, axis=1).tolist()
    return by_layout


def speed(root: Path, steps: int, repeats: int) -> dict[str, float]:
    from annotate.sim.libero.labels import mask_boxes
    from annotate.sim.libero.replay import BoxMode, Replayer
    from annotate.sim.libero.scene import scene_for

    refs, _, _ = source.list_episodes(root)
    ref = refs[0]
    listing = hdf5.open_file(ref.path)
    resolved = tasks.resolve(ref.path, listing.attrs, None)
    demo = hdf5.read_demo(ref.path, ref.key.rsplit("/", 1)[-1], images=False)
    size = listing.image_size or 128
    from annotate.sim.libero.scene import LiberoScene

    scene = scene_for(resolved.bddl_text, resolved.bddl_path)
    t0 = time.perf_counter()
    LiberoScene(scene.bddl_path).close()  # what a worker pays once per task: build + reset
    build = time.perf_counter() - t0
    seg = Replayer(scene, size, BoxMode.segmentation)
    proj = Replayer(scene, size, BoxMode.projection)
    states = demo.states[:steps]
    seg.replay(states[:3])  # warm up GL buffers and caches

    def per_step(fn) -> float:
        best = []
        for _ in range(repeats):
            start = time.perf_counter()
            for s in states:
                fn(s)
            best.append((time.perf_counter() - start) / len(states))
        return statistics.median(best)

    renderer = seg.renderer
    assert renderer is not None
    bare = per_step(lambda s: renderer.bare_segmentation())
    set_state = per_step(scene.set_state)
    decode = per_step(lambda s: mask_boxes(renderer.geom_ids(), scene.objects))

    def per_step_episode(rep) -> float:  # one replay call over all the steps, as an annotation runs it
        runs = []
        for _ in range(repeats):
            start = time.perf_counter()
            rep.replay(states)
            runs.append((time.perf_counter() - start) / len(states))
        return statistics.median(runs)

    full_seg = per_step_episode(seg)
    full_proj = per_step_episode(proj)
    return {"scene_build_s": build, "bare_seg_ms": bare * 1e3, "set_state_ms": set_state * 1e3,
            "render_decode_boxes_ms": decode * 1e3, "replay_seg_ms": full_seg * 1e3, "replay_proj_ms": full_proj * 1e3,
            "steps": len(states)}


def generated(sample: Path, per_layout: int) -> Path:
    """A temporary folder with the sample and `per_layout` fresh demos of each layout."""
    import shutil
    import tempfile

    from annotate.sim.libero.generate import GenerateOptions, generate

    root = Path(tempfile.mkdtemp(prefix="bench-libero-"))
    shutil.copytree(sample, root / "sample")
    for variant in (hdf5.ORIGINAL, hdf5.OPENVLA):
        start = time.perf_counter()
        rep = generate(GenerateOptions(suite="libero_spatial", task=0, demos=per_layout, out=root / variant / "libero_spatial",
                                       variant=variant, first_init=1, max_attempts=2 * per_layout))
        print(f"generated {rep.kept} {variant} demo(s) in {time.perf_counter() - start:.0f} s ({rep.attempts} attempts)")
    return root


def report(layout: str, m: dict[str, list], orientation: str) -> None:
    n = len(m["iou_seg"])
    print(f"Label quality, layout {layout} ({n} scripted demos, orientation {orientation})")
    print(f"{'metric':42s} {'mean':>8s} {'median':>8s} {'max/min':>8s} {'goal':>8s}")
    print(f"{'layout detected as written':42s} {np.mean(m['layout_ok']):8.2f} {'':8s} {'':8s} {'1.00':>8s}")
    err = np.array(m["start_err"], dtype=float)
    print(f"{'subtask start error, steps':42s} {err.mean():8.2f} {np.median(err):8.1f} {err.max():8.0f} {'<= 3':>8s}")
    kinds = sorted({k for k, _ in m["by_kind"]})
    for kind in kinds:
        e = np.array([v for k, v in m["by_kind"] if k == kind], dtype=float)
        print(f"{'  ' + kind + ' subtasks (' + str(len(e)) + ')':42s} {e.mean():8.2f} {np.median(e):8.1f} {e.max():8.0f}")
    print(f"{'subtask count matches the script':42s} {np.mean(m['subtask_count_ok']):8.2f} {'':8s} {'':8s} {'1.00':>8s}")
    for key, label in (("iou_seg", "box IoU vs truth, segmentation (default)"), ("iou_proj", "box IoU vs truth, projection")):
        v = np.array(m[key])
        print(f"{label:42s} {v.mean():8.3f} {np.median(v):8.3f} {v.min():8.3f} {'>= 0.9' if key == 'iou_seg' else '':>8s}")
    px = np.array(m["px_err"])
    print(f"{'gripper pixel error vs robosuite, px':42s} {px.mean():8.2f} {np.median(px):8.2f} {px.max():8.2f} {'<= 2':>8s}\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--input", type=Path, default=resource_dir("data_samples") / "libero")
    ap.add_argument("--orientation", default="openvla", choices=[o.value for o in Orientation])
    ap.add_argument("--generate", type=int, default=0,
                    help="Also generate this many demos per layout of LIBERO-Spatial task 0 (into a temporary folder) and score them.")
    ap.add_argument("--speed-steps", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    load = os.getloadavg()
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} CPUs; input {args.input}\n")

    root = args.input
    if args.generate:
        root = generated(args.input, args.generate)
    for layout, m in sorted(quality(root, Orientation(args.orientation)).items()):
        report(layout, m, args.orientation)

    s = speed(root, args.speed_steps, args.repeats)
    bare = s["bare_seg_ms"]
    print(f"Replay cost per step ({s['steps']} steps, median of {args.repeats}; scene build {s['scene_build_s']:.1f} s once per task)")
    print(f"{'stage':42s} {'ms/step':>8s} {'x bare':>8s}")
    for key, label in (("bare_seg_ms", "bare segmentation render (baseline)"), ("set_state_ms", "state set + forward"),
                       ("render_decode_boxes_ms", "segmentation render + decode + boxes"),
                       ("replay_seg_ms", "full replay step, segmentation boxes"),
                       ("replay_proj_ms", "full replay step, projected boxes")):
        print(f"{label:42s} {s[key]:8.2f} {s[key] / bare:8.2f}")
    print(f"\nratio full replay step / bare segmentation render: {s['replay_seg_ms'] / bare:.2f}x (goal <= 1.5x)")
    if args.generate:
        import shutil

        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
