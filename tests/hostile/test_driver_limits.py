"""The driver keeps the workers' limits (issue 20, part 3): what the driver reads per episode is
read on the executor under --max-worker-mb, or bounded; metadata numbers, templates, names and
columns from the input cannot end or mislabel the whole run.

Each case builds its input in a temp dir beside good episodes, runs the real CLI and checks the
exit code, the file named, no traceback, and (for the bombs) the peak RSS and seconds of the run
and its workers (getrusage of a child process)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from helpers_bombs import PEAK_MB_SOURCE, run_cli_measured
from helpers_driver import add_v21_episode, edit_info_text, lerobot_v3, v21_input, zstd_bomb
from helpers_listing import FAST, REPO, SAMPLES, assert_annotated, assert_outcome, copy_tree, invoke, plain_input

PEAK_MB = 700  # the run and its workers; the zstd bomb alone decodes to 900 MB


@pytest.fixture(scope="module")
def zstd_bomb_input(tmp_path_factory) -> tuple[Path, Path]:
    """Three good v2.1 episodes and one whose 50 KB file decodes to 900 MB (built once)."""
    root = v21_input(tmp_path_factory.mktemp("bomb"))
    bomb = add_v21_episode(root, 3, writer=lambda p: zstd_bomb(p, 3))
    return root, bomb


def test_polarity_reads_run_on_the_workers_under_their_memory_limit(zstd_bomb_input, tmp_path):
    """The gripper polarity is inferred from the episodes before the run; that read used to decode
    the bomb in the driver (past --max-worker-mb: 1.7 GB peak). Now it runs on the workers, the
    bomb costs its vote, and is rejected alone when annotated, naming the limit."""
    root, bomb = zstd_bomb_input
    res = run_cli_measured(["teleop", "--input", root, "--out", tmp_path / "out", "--workers", "2",
                            "--max-worker-mb", "400", "--quiet", "--images", "none"], cwd=REPO)
    print(f"\nzstd bomb (900 MB decoded): exit {res['code']}, peak {res['peak_mb']:.0f} MB, {res['seconds']:.1f} s")
    assert_outcome(res["out"], res["code"], 3, bomb, "400 MB")
    m = assert_annotated(tmp_path / "out", 3, bomb)
    assert "--max-worker-mb" in m["rejects"][0]["reason"]
    assert res["peak_mb"] < PEAK_MB


def test_the_driver_reads_no_plain_recording_either(tmp_path):
    """Plain recordings declare no rate: the output rate is detected from the first episodes'
    timestamps before the run, and the polarity read from all of them. Both reads run on the
    workers: a second recording of 50 KB that decodes to 900 MB costs its episode alone, the
    driver stays small (it decoded it there: 1.2 GB peak)."""
    from helpers_driver import plain_zstd_bomb

    root = plain_input(tmp_path)
    bomb = root / "ep_001.parquet"
    plain_zstd_bomb(bomb)
    res = run_cli_measured(["teleop", "--input", root, "--out", tmp_path / "out", "--workers", "2",
                            "--max-worker-mb", "400", "--quiet", "--images", "none"], cwd=REPO)
    print(f"\nplain zstd bomb (900 MB decoded): exit {res['code']}, peak {res['peak_mb']:.0f} MB, {res['seconds']:.1f} s")
    assert_outcome(res["out"], res["code"], 3, bomb, "400 MB")
    assert_annotated(tmp_path / "out", 2, bomb)
    assert res["peak_mb"] < PEAK_MB
    m = json.loads((tmp_path / "out/meta/manifest.json").read_text())
    assert m["options"]["fps_out"] == 10.0  # detected from the good recordings (60 Hz), then --fps-out


def test_polarity_is_the_same_for_any_worker_count(tmp_path):
    root = v21_input(tmp_path, n=4)
    lines = []
    for w in ("1", "2"):
        res = invoke("teleop", "--input", root, "--out", tmp_path / f"w{w}", "--workers", w, "--quiet", "--images", "none")
        assert res.exit_code == 0, res.output
        lines.append(next(line for line in res.output.splitlines() if line.startswith("gripper: inferred")))
    assert lines[0] == lines[1]
    m1, m2 = (json.loads((tmp_path / f"w{w}/meta/manifest.json").read_text()) for w in ("1", "2"))
    assert m1["fingerprint"] == m2["fingerprint"]


def test_polarity_reads_at_most_a_bounded_sample(monkeypatch):
    from annotate.episode import EpisodeRef
    from annotate.sources.teleop import gripper_polarity

    refs = [EpisodeRef("teleop", f"episode_{i:06d}", Path("x"), "") for i in range(100_000)]
    picked = gripper_polarity.sample(refs)
    assert len(picked) == gripper_polarity.SAMPLE
    assert picked == gripper_polarity.sample(list(refs))  # deterministic, whatever the subset
    assert picked[0] is refs[0] and picked[-1].key > "episode_099000"


def test_a_column_named_twice_rejects_its_recording_alone(tmp_path):
    root = plain_input(tmp_path)
    csv = root / "ep_002.csv"
    lines = csv.read_text().splitlines(True)
    lines[0] = lines[0].replace("clutch", "x")
    csv.write_text("".join(lines))
    for workers in ("1", "2"):
        out = tmp_path / f"out{workers}"
        res = invoke("teleop", "--input", root, "--out", out, "--workers", workers, "--quiet", "--images", "none")
        assert_outcome(res.output, res.exit_code, 3, csv, "column 'x' appears 2 times")
        assert_annotated(out, 2, csv)


@pytest.mark.parametrize("template", ["{chunk_index:0>200000000}", "{chunk_index:03d}{file_index!r}",
                                      "{chunk_index:{file_index}}", "{chunk_index:,}", "{chunk_index:x<9}"])
def test_path_templates_take_only_lerobots_format_specs(template, tmp_path):
    root = lerobot_v3(tmp_path)
    edit_info_text(root, "chunk-{chunk_index:03d}/file-{file_index:03d}.parquet", f"chunk-{template}/file.parquet")
    t0 = time.perf_counter()
    res = run_cli_measured(["teleop", "--input", root, "--out", tmp_path / "out", *FAST], cwd=REPO)
    print(f"\ntemplate {template}: exit {res['code']}, peak {res['peak_mb']:.0f} MB, {time.perf_counter() - t0:.1f} s")
    assert_outcome(res["out"], res["code"], 2, root / "meta/info.json", "'data_path'", "fix meta/info.json")
    assert res["peak_mb"] < 400  # the 200 MB string is never built (it was 4.1 GB)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("old, new, field", [
    ('"video.height": 64', '"video.height": 1e400', "features.observation.images.front.info.video.height"),
    ('"fps": 60.0', '"fps": -1e999', "fps"),
    ('"chunks_size": 1000', '"chunks_size": 1' + "0" * 4000, "chunks_size"),
    ('"video.width": 64', '"video.width": 1000000', "width 1000000"),
    ('"fps": 60.0', '"fps": 1e300', "'fps'"),
])
def test_absurd_numbers_in_info_json_are_usage_errors_naming_the_field(old, new, field, tmp_path):
    root = lerobot_v3(tmp_path)
    edit_info_text(root, old, new)
    res = invoke("teleop", "--input", root, "--out", tmp_path / "out", *FAST)
    assert_outcome(res.output, res.exit_code, 2, root / "meta/info.json", field)
    assert not (tmp_path / "out").exists()


def test_absurd_numbers_in_an_episodes_file_cost_their_record(tmp_path):
    root = plain_input(tmp_path)
    path = root / "episodes.jsonl"
    lines = path.read_text().splitlines()
    lines[1] = lines[1].replace('"task"', '"fps": 1e400, "task"')
    path.write_text("\n".join(lines) + "\n")
    res = invoke("teleop", "--input", root, "--out", tmp_path / "out", *FAST)
    assert_outcome(res.output, res.exit_code, 3, path, "'fps'", "not a finite number")
    assert_annotated(tmp_path / "out", 2)


@pytest.fixture
def nested():
    """`nest(folder, depth)`: `depth` nested folders below `folder`, removed after the test by
    rm (pytest's own clean-up of old temp dirs uses shutil.rmtree, which recurses and would fail
    on them in a later session, any helper's)."""
    made: list[Path] = []

    def nest(folder: Path, depth: int) -> None:
        made.append(folder)
        _nest(folder, depth)

    yield nest
    for folder in made:
        subprocess.run(["rm", "-rf", "--", str(folder)], check=True)


def _nest(folder: Path, depth: int) -> None:
    """`depth` nested folders below `folder` (relative mkdirs: the full path passes PATH_MAX)."""
    folder.mkdir()
    cwd = os.getcwd()
    os.chdir(folder)
    try:
        for _ in range(depth):
            os.mkdir("a")
            os.chdir("a")
    finally:
        os.chdir(cwd)


def test_1500_nested_folders_are_walked_without_recursion(tmp_path, nested):
    root = copy_tree(SAMPLES / "clevrskills", tmp_path / "in")
    nested(root / "deep", 1500)
    res = invoke("clevrskills", "--input", root, "--out", tmp_path / "out", *FAST)
    assert res.exit_code == 0, res.output
    assert "Traceback" not in res.output and "RecursionError" not in res.output
    assert_annotated(tmp_path / "out", 6)
    nested(tmp_path / "out" / "meta" / "deep", 1500)  # a reader walks a dataset's folders too
    res = invoke("validate", tmp_path / "out")
    assert "RecursionError" not in res.output and "Traceback" not in res.output
    from annotate import safe_io
    assert sum(1 for _ in safe_io.walk(tmp_path / "in" / "deep")) == 1501


@pytest.mark.sim  # reads the task files the libero package ships (BDDL): the libero extra
def test_libero_walk_survives_nesting(tmp_path, nested):
    from annotate.sources.libero import source

    root = copy_tree(SAMPLES / "libero", tmp_path / "in")
    nested(root / "deep", 1500)
    refs, rejects, _ = source.list_episodes(root)
    assert refs and not rejects


def test_a_non_utf8_episode_folder_is_rejected_alone_naming_its_bytes(tmp_path):
    root = copy_tree(SAMPLES / "clevrskills", tmp_path / "in")
    victim = sorted(p for p in root.rglob("traj_*") if p.is_dir())[0]
    bad = os.fsencode(victim.parent) + b"/traj_\xff\xfe"
    os.rename(os.fsencode(victim), bad)
    shown = bad.decode("utf-8", "backslashreplace")
    res = invoke("clevrskills", "--input", root, "--out", tmp_path / "out", *FAST)
    assert_outcome(res.output, res.exit_code, 3, shown, "not UTF-8")
    m = assert_annotated(tmp_path / "out", 5)
    assert [r["file"] for r in m["rejects"]] == [shown]


@pytest.mark.sim  # reads the task files the libero package ships (BDDL): the libero extra
def test_a_non_utf8_hdf5_attribute_rejects_its_file_naming_the_attribute(tmp_path):
    import h5py
    import numpy as np

    from annotate.sources.libero import source

    root = copy_tree(SAMPLES / "libero", tmp_path / "in")
    (good,) = sorted(root.rglob("*.hdf5"))
    victim = good.with_name("z_" + good.name)  # a second copy of the task's demos, to break
    shutil.copyfile(good, victim)
    with h5py.File(victim, "r+") as f:
        f["data"].attrs["problem_info"] = np.bytes_(b'{"language_instruction": "pick \xff\xfe up"}')
    refs, rejects, _ = source.list_episodes(root)
    (reject,) = rejects
    assert reject["file"] == str(victim)
    assert "data.attrs['problem_info']" in reject["reason"] and "not UTF-8" in reject["reason"]
    assert refs and {r.path for r in refs} == {good}  # the other file still lists


@pytest.mark.sim  # reads the task files the libero package ships (BDDL): the libero extra
def test_a_huge_hdf5_attribute_is_refused_and_costs_the_driver_nothing(tmp_path):
    """A 400 MB attribute (dense attribute storage allows it) is refused from its stored size,
    naming it, and the file's demos are not listed; the other file lists. libhdf5 decodes an
    attribute's data whenever it opens or lists it (about 1.3 GB of peak, 3x the attribute), so
    the files are opened on the executor's workers: the driver's own peak stays that of its
    imports (it was 1.3 GB when the driver listed)."""
    import sys

    import h5py
    import numpy as np

    root = copy_tree(SAMPLES / "libero", tmp_path / "in")
    (good,) = sorted(root.rglob("*.hdf5"))
    victim = good.with_name("z_" + good.name)
    with h5py.File(good, "r") as src, h5py.File(victim, "w", libver="latest") as f:
        data = f.create_group("data")  # a new group in the new format: its attributes may be dense
        for name in src["data"]:
            src.copy(src["data"][name], data, name)
        for k, v in src["data"].attrs.items():
            data.attrs[k] = v
        data.attrs.create("env_args", np.zeros(400 << 17))  # 400 MB of float64
    probe = PEAK_MB_SOURCE + ("import json, resource, sys, time\n"
             "from annotate.commands.common import executor_map\n"
             "from annotate.executors.factory import make_executor\n"
             "from annotate.sources.libero import source\n"
             "t = time.perf_counter()\n"
             "with make_executor('local', 2) as ex:\n"
             "    refs, rejects, facts = source.list_episodes(sys.argv[1], None, executor_map(ex))\n"
             "print(json.dumps({'refs': sorted({str(r.path) for r in refs}), 'rejects': rejects, 'seconds': time.perf_counter() - t,\n"
             "                  'objects': sorted(facts['objects']), 'peak_mb': peak_mb()}))\n")
    res = subprocess.run([sys.executable, "-c", probe, str(root)], cwd=REPO, capture_output=True, text=True, timeout=300,
                         env={**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])})
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    print(f"\nHDF5 attribute of 400 MB: listing on 2 workers, driver peak {out['peak_mb']:.0f} MB, {out['seconds']:.1f} s")
    (reject,) = out["rejects"]
    assert reject["file"] == str(victim) and "data.attrs['env_args']" in reject["reason"] and "419 MB" in reject["reason"]
    assert out["refs"] == [str(good)] and out["objects"] == [str(good)]
    assert out["peak_mb"] < 400


def test_an_input_column_named_like_ours_is_renamed_not_clobbered(tmp_path):
    root = lerobot_v3(tmp_path)
    p = root / "data/chunk-000/file-000.parquet"
    t = pq.read_table(p)
    t = t.append_column("source.action", pa.array(t.column("frame_index").to_numpy() * 2))
    pq.write_table(t, p)
    out = tmp_path / "out"
    res = invoke("teleop", "--input", root, "--out", out, *FAST)
    assert res.exit_code == 0, res.output
    m = json.loads((out / "meta/manifest.json").read_text())
    assert m["options"]["passthrough"]["source.action"] == "action"
    assert m["options"]["passthrough"]["source.source.action"] == "source.action"
    data = pq.read_table(next((out / "data").rglob("*.parquet")))
    assert len(set(data.column_names)) == len(data.column_names)
    assert data.column("source.source.action").to_pylist() == (data.column("source.frame_index").to_numpy() * 2).tolist()
    assert invoke("validate", out).exit_code == 0


def test_output_names_do_not_depend_on_the_column_order():
    from annotate.sources.teleop.source import output_names

    a = output_names(["source.action", "action", "gripper_closed", "x"])
    b = output_names(["x", "gripper_closed", "action", "source.action"])
    assert a == b == {"action": "source.action", "gripper_closed": "source.gripper_closed",
                      "source.action": "source.source.action", "x": "x"}


def _big_meta(src: Path, dst: Path, n: int) -> Path:
    """The v3.0 sample with `n` more rows in meta/episodes (spans back to back, data not written)."""
    import numpy as np

    root = copy_tree(src, dst)
    p = root / "meta/episodes/chunk-000/file-000.parquet"
    t = pq.read_table(p)
    last = t.slice(len(t) - 1).to_pylist()[0]
    idx = np.arange(3, 3 + n)
    cols = {}
    for f in t.schema:
        if f.name == "episode_index":
            a = pa.array(idx)
        elif f.name in ("dataset_from_index", "dataset_to_index"):
            a = pa.array(last["dataset_to_index"] + (idx - (3 if f.name == "dataset_from_index" else 2)) * 100)
        elif f.name == "length":
            a = pa.array(np.full(n, 100))
        elif f.name.endswith("_timestamp"):
            end = last[f.name.replace("from_", "to_")]
            a = pa.array(end + (idx - (3 if "from_" in f.name else 2)) * 100 / 60)
        elif f.name == "tasks":
            a = pa.array([last["tasks"]] * n, f.type)
        else:
            a = pa.array(np.full(n, last[f.name]), f.type)
        cols[f.name] = a
    pq.write_table(pa.concat_tables([t, pa.table(cols, schema=t.schema)]), p)
    return root


def test_many_episode_rows_with_few_demos_stay_bounded(tmp_path):
    """300,000 rows in meta/episodes, --demos 2: the listing reads them as arrays and the polarity
    a bounded sample (it was 59 s and 737 MB; the issue's figure, an idle machine)."""
    root = _big_meta(SAMPLES / "teleop" / "lerobot_v3", tmp_path / "big", 300_000)
    res = run_cli_measured(["teleop", "--input", root, "--out", tmp_path / "out", "--demos", "2", *FAST], cwd=REPO,
                           timeout=900)
    print(f"\n300k meta/episodes rows, --demos 2: exit {res['code']}, peak {res['peak_mb']:.0f} MB, {res['seconds']:.1f} s")
    assert res["code"] in (0, 3) and "Traceback" not in res["out"], res["out"]
    m = json.loads((tmp_path / "out/meta/manifest.json").read_text())
    assert m["counts"]["listed"] == 300_003 and m["counts"]["selected"] == 2
    assert res["peak_mb"] < 650


def _wide(tmp: Path, n: int) -> Path:
    import numpy as np

    root = lerobot_v3(tmp)
    p = root / "data/chunk-000/file-000.parquet"
    t = pq.read_table(p)
    z = pa.array(np.zeros(len(t), np.float32))
    pq.write_table(pa.Table.from_arrays(list(t.columns) + [z] * n, names=t.column_names + [f"extra_{i}" for i in range(n)]), p)
    return root


def test_extra_columns_cost_linearly(tmp_path):
    """Per-episode time with 500 and 2,000 pass-through columns: linear, not quadratic (each
    column used to look its name up in a list of all of them: 1,000 columns 11 s, 4,000 90 s)."""
    from annotate.shards.dataset import episode_table
    from annotate.sources.teleop import source

    seconds = {}
    for n in (500, 2000):
        root = _wide(tmp_path / str(n), n)
        layout, refs, _ = source.open_input(root)
        t0 = time.perf_counter()
        options = source.make_options(layout, {}, images="none", gripper_open_value=1.0, gripper_closed_value=0.0)
        spec = source.source_spec(options)
        ep = source.annotate_episode(refs[0], options)
        episode_table(ep.columns, spec.schema())
        seconds[n] = time.perf_counter() - t0
        assert sum(name.startswith("extra_") for name in ep.columns) == n
    print(f"\n500 columns {seconds[500]:.2f} s, 2000 columns {seconds[2000]:.2f} s ({seconds[2000] / seconds[500]:.1f}x)")
    assert seconds[2000] < 8 * seconds[500] + 1.0  # 4x the columns; quadratic would be 16x


DRIVER_PEAK = PEAK_MB_SOURCE + (
    "import json, sys\n"
    "from cli import main\n"
    "sys.argv = ['annotate', *sys.argv[1:]]\n"
    "try:\n"
    "    main()\n"
    "except SystemExit as e:\n"
    "    code = e.code or 0\n"
    "print('PEAK ' + json.dumps({'code': code, 'peak_mb': peak_mb()}))\n"
)


def test_a_huge_info_json_costs_the_driver_nothing(clevr_input, tmp_path):
    """The dataset's object slots and robot come from every selected demo's info.json and
    ep_info.json, read on the workers (`Listing.scan`): a 60 MB info.json (under the 64 MB cap of
    a metadata file, so it is a genuine demo and annotated) cost the driver 390 MB when it read
    them all itself."""
    import sys

    root = copy_tree(clevr_input, tmp_path / "in")
    victim = sorted(root.rglob("info.json"))[0]
    info = json.loads(victim.read_text())
    info["padding"] = [0.5] * (12 << 20)  # 60 MiB of JSON ("0.5, " each), ~400 MB as Python objects
    victim.write_text(json.dumps(info))
    out = tmp_path / "out"
    res = subprocess.run([sys.executable, "-c", DRIVER_PEAK, "clevrskills", "--input", str(root), "--out", str(out),
                          "--images", "none", "--workers", "2", "--quiet"], cwd=REPO, capture_output=True, text=True,
                         timeout=600, env={**os.environ, "PYTHONPATH": str(REPO)})
    line = [x for x in res.stdout.splitlines() if x.startswith("PEAK ")]
    assert line, res.stdout + res.stderr
    got = json.loads(line[-1][5:])
    print(f"\ninfo.json of {victim.stat().st_size >> 20} MB: exit {got['code']}, driver peak {got['peak_mb']:.0f} MB")
    assert got["code"] == 0, res.stdout + res.stderr
    manifest = json.loads((out / "meta/manifest.json").read_text())
    assert manifest["counts"]["annotated"] == len(list(root.rglob("info.json")))
    assert got["peak_mb"] < 300
