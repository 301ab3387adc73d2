"""Memory and time bombs (issue 11, part 2): each bad episode is refused before it allocates,
alone, with the file named; the good episode beside it is annotated; the run stays small.

Each ClevrSkills case runs the real CLI in a child process (2 workers, so the per-worker limit
is in force) and reads the peak RSS of the run and its workers with getrusage(RUSAGE_CHILDREN).
"""

from __future__ import annotations

import gzip
import json
import shutil
from pathlib import Path

import pytest

from annotate.safe_pickle import PickleRefused, load_restricted
from helpers_bombs import CLEVR_BOMBS, PEAK_MB_SOURCE, libero_unwritten_images, run_cli_measured

ROOT = Path(__file__).resolve().parents[2]
PEAK_LIMIT_MB = 1024


def _two_episodes(clevr_input: Path, dst: Path) -> tuple[Path, Path]:
    """A good episode and a copy to break, in a fresh input folder."""
    episodes = sorted(p for p in clevr_input.rglob("traj_*") if p.is_dir())
    good, bad = dst / "good" / episodes[0].name, dst / "bad" / episodes[1].name
    shutil.copytree(episodes[0], good)
    shutil.copytree(episodes[1], bad)
    return good, bad


def _annotate(input_path: Path, out: Path, *extra: str) -> dict:
    return run_cli_measured(["clevrskills", "--input", input_path, "--out", out, "--workers", "2",
                             "--image-size", "32", "--quiet", *extra], cwd=ROOT)


@pytest.fixture(scope="module")
def baseline(clevr_input, tmp_path_factory):
    """The same run with both episodes good: what the bombs are compared with."""
    root = tmp_path_factory.mktemp("baseline")
    _two_episodes(clevr_input, root / "in")
    res = _annotate(root / "in", root / "out")
    assert res["code"] == 0, res["out"]
    print(f"\nbaseline (2 good episodes): peak {res['peak_mb']:.0f} MB, {res['seconds']:.1f} s")
    return res


@pytest.mark.parametrize("bomb", list(CLEVR_BOMBS))
def test_clevrskills_bomb_is_rejected_alone_and_small(bomb, clevr_input, baseline, tmp_path):
    good, bad = _two_episodes(clevr_input, tmp_path / "in")
    rel = CLEVR_BOMBS[bomb](bad)
    out = tmp_path / "out"
    res = _annotate(tmp_path / "in", out)
    print(f"\n{bomb}: exit {res['code']}, peak {res['peak_mb']:.0f} MB, {res['seconds']:.1f} s "
          f"(baseline {baseline['peak_mb']:.0f} MB, {baseline['seconds']:.1f} s)")
    assert res["code"] == 3, res["out"]
    assert "Traceback" not in res["out"]
    assert str(bad / rel) in "".join(res["out"].split())  # the summary names the file (rich wraps long lines)
    manifest = json.loads((out / "meta/manifest.json").read_text())
    (reject,) = manifest["rejects"]
    assert reject["file"] == str(bad / rel), reject
    assert "unexpected error" not in reject["reason"], reject
    assert manifest["counts"]["annotated"] == 1
    assert res["peak_mb"] < PEAK_LIMIT_MB


def test_gz_and_bz2_members_are_capped_while_decompressing(tmp_path):
    bomb = tmp_path / "trace.pickle.gz"
    with gzip.open(bomb, "wb", compresslevel=1) as fh:
        for _ in range(64):
            fh.write(bytes(1 << 20))
    with pytest.raises(PickleRefused, match="decompresses to more than") as err:
        load_restricted(bomb, max_bytes=8 << 20)
    assert str(bomb) in str(err.value)


def test_a_tiny_worker_limit_is_a_usage_error_and_writes_nothing(clevr_input, tmp_path):
    out = tmp_path / "out"
    res = _annotate(clevr_input, out, "--max-worker-mb", "64")
    assert res["code"] == 2 and "--max-worker-mb" in res["out"] and "Traceback" not in res["out"]
    assert not out.exists()


def test_an_episode_past_the_worker_limit_fails_alone(clevr_input, tmp_path):
    """A genuine but too-large episode (here: one that allocates 2 GB) hits the worker's
    --max-worker-mb as a MemoryError and is rejected with the limit named; the rest is annotated."""
    import io

    from rich.console import Console

    from annotate.shards.dataset import read_manifest
    from annotate.labels.motion import MotionThresholds
    from annotate.pipeline import run
    from annotate.sources.clevrskills import source as clevr
    from annotate.subset import select
    from helpers_bombs import greedy_spec

    refs, _ = clevr.list_episodes(clevr_input)
    selected = select(refs, None, 0)
    victim = selected[1].key
    from annotate.sources.clevrskills.objects import dataset_objects

    options = clevr.ClevrSkillsOptions(images="none", thresholds=MotionThresholds(), objects=dataset_objects(selected))
    spec = greedy_spec(options, (victim,), mb=2048)
    out = tmp_path / "out"
    summary = run(spec, selected, out, workers=2, listed=len(refs), listing_rejects=[], selection={},
                  input_path=clevr_input, command="test", console=Console(file=io.StringIO()), progress=False,
                  max_worker_mb=768)
    assert summary.exit_code == 3 and summary.annotated == len(selected) - 1
    (reject,) = read_manifest(out)["rejects"]
    assert reject["episode"] == victim
    assert "ran out of memory under the worker limit of 768 MB" in reject["reason"] and "--max-worker-mb" in reject["reason"]


LIBERO_SAMPLE = ROOT / "data_samples/libero/libero_spatial"


@pytest.mark.sim  # reads the task files the libero package ships (BDDL): the libero extra
def test_libero_file_declaring_huge_frames_cannot_take_over_the_run(tmp_path):
    """Two demos declaring 3400 px frames they never wrote, beside one good 128 px demo: the run's
    frame size stays 128, the liars are refused from their metadata, the good demo reads."""
    import subprocess
    import sys

    src = next(LIBERO_SAMPLE.glob("*.hdf5"))
    (tmp_path / "in").mkdir()
    shutil.copy(src, tmp_path / "in" / src.name)
    liar = tmp_path / "in" / "downloaded" / src.name  # the same task, so it lists
    liar.parent.mkdir()
    libero_unwritten_images(liar)
    probe = PEAK_MB_SOURCE + (
        "import json, resource, sys\n"
        "from pathlib import Path\n"
        "from annotate.episode import EpisodeError\n"
        "from annotate.formats import libero_hdf5 as hdf5\n"
        "from annotate.sources.libero import source\n"
        "refs, rejects, facts = source.list_episodes(Path(sys.argv[1]))\n"
        "sizes = facts['image_sizes']\n"
        "size = int(max(sizes, key=lambda s: sizes[s]))\n"
        "outcome = {}\n"
        "for ref in refs:\n"
        "    try:\n"
        "        d = hdf5.read_demo(ref.path, ref.key.rsplit('/', 1)[-1], images=True, image_size=size)\n"
        "        outcome[ref.key] = ['ok', str(ref.path), str(d.agentview.shape)]\n"
        "    except EpisodeError as e:\n"
        "        outcome[ref.key] = ['rejected', e.file, e.reason]\n"
        "print(json.dumps({'size': size, 'sizes': sizes, 'outcome': outcome,\n"
        "                  'peak_mb': peak_mb()}))\n"
    )
    res = subprocess.run([sys.executable, "-c", probe, str(tmp_path / "in")], cwd=ROOT, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    got = json.loads(res.stdout.strip().splitlines()[-1])
    print(f"\nlibero 3400px unwritten frames: peak {got['peak_mb']:.0f} MB, sizes {got['sizes']}")
    assert got["size"] == 128
    statuses = {k: v[0] for k, v in got["outcome"].items()}
    assert sorted(statuses.values()) == ["ok", "rejected", "rejected"]
    for key, (status, file, reason) in got["outcome"].items():
        if status == "rejected":
            assert file == str(liar) and "3400" in reason, reason
    assert got["peak_mb"] < PEAK_LIMIT_MB


def test_libero_demo_with_unwritten_frames_of_the_right_size_is_refused(tmp_path):
    from annotate.episode import EpisodeError
    from annotate.formats import libero_hdf5 as hdf5

    liar = tmp_path / "liar_demo.hdf5"
    libero_unwritten_images(liar, side=128, steps=40)
    assert hdf5.open_file(liar).image_size is None
    with pytest.raises(EpisodeError, match="never wrote") as err:
        hdf5.read_demo(liar, "demo_0", images=True, image_size=128)
    assert err.value.file == str(liar)
