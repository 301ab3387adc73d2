"""Same bytes on every executor: local 1 worker, a local pool, an embedded Ray, a running Ray cluster.

Every CLI run is a subprocess (an in-process `ray.init` leaks between tests). The cluster is a
real `ray start --head` on 127.0.0.1 with token authentication on, and it runs WITHOUT
PYTHONHASHSEED, so an output that depends on set order shows up as a difference. Teardown kills
the cluster's own process group, never `ray stop --force` (that stops every Ray on the machine).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from annotate.executors.base import Context, WorkerDied, chunk_size, map_unordered
from output_equality import same_output
from helpers_ports import free_port

REPO = Path(__file__).resolve().parents[1]
RAY = Path(sys.executable).parent / "ray"


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("HYT_TEST_", "RAY_ADDRESS"))}
    env.pop("PYTHONHASHSEED", None)
    env |= {"PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]), "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0",
            "HF_HUB_OFFLINE": "1", "RERUN_ANALYTICS": "0"}
    return env | extra


def cli(*args: object, env: dict[str, str] | None = None, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", "from cli import main; main()", *map(str, args)], cwd=REPO,
                          env=env or _env(), capture_output=True, text=True, timeout=timeout)


# --------------------------------------------------------------------------- no Ray needed


class _FakeExecutor:
    """Runs chunks at once; a chunk holding a 'bad' item dies whole (as a killed worker does)."""

    kind, workers = "fake", 2

    def __init__(self) -> None:
        self.submitted: list[list[str]] = []

    def context(self, value):  # noqa: ANN001
        return Context("t", value)

    def submit(self, fn, items, ctx):  # noqa: ANN001
        self.submitted.append(list(items))
        return len(self.submitted) - 1

    def wait(self, handles):  # noqa: ANN001
        h = min(handles)
        items = self.submitted[h]
        if "bad" in items:
            return [(h, WorkerDied("worker process died"))]
        return [(h, [f"{i}!" for i in items])]


def test_a_chunk_that_died_is_split_and_only_the_guilty_item_is_lost():
    ex = _FakeExecutor()
    items = ["a", "b", "bad", "c", "d"]
    got = dict(map_unordered(ex, None, items, ex.context(None), chunk=2))  # type: ignore[arg-type]
    assert got == {0: "a!", 1: "b!", 2: WorkerDied("worker process died"), 3: "c!", 4: "d!"}
    assert ["bad"] in ex.submitted and ["bad", "c"] in ex.submitted


def test_chunks_stay_small_enough_to_balance():
    assert chunk_size(6, 2) == 1 and chunk_size(120, 2) == 3 and chunk_size(100_000, 8) == 32


def test_ray_address_without_ray_executor_is_a_usage_error(clevr_input, tmp_path):
    res = cli("clevrskills", "--input", clevr_input, "--out", tmp_path / "o", "--ray-address", "auto", "--quiet")
    assert res.returncode == 2 and "--ray-address needs --executor ray" in res.stderr
    assert not (tmp_path / "o").exists()


@pytest.fixture(scope="module")
def clevr_local(clevr_input, annotated):
    """The reference: one local worker (inline; shared with test_store: read-only)."""
    run = annotated("clevrskills", "--input", clevr_input, "--image-size", "32", "--file-mb", "0.01")
    assert run.exit_code == 0, run.output
    return run.out


def _kill_env(tmp_path: Path, victim: str, always: bool) -> dict[str, str]:
    return _env(HYT_TEST_KILL_KEY=victim, HYT_TEST_KILL_MARKER=str(tmp_path / "killed"),
                **({"HYT_TEST_KILL_ALWAYS": "1"} if always else {}))


def _victim(clevr_local: Path) -> str:
    """An episode in the middle of the run."""
    return sorted(json.loads((clevr_local / "meta" / "manifest.json").read_text())["source_fingerprints"])[2]


CLEVR_ARGS = ("--image-size", "32", "--file-mb", "0.01", "--quiet")


def test_local_pool_killed_once_gives_the_same_bytes(clevr_input, clevr_local, tmp_path):
    out = tmp_path / "w2"
    res = cli("clevrskills", "--input", clevr_input, "--out", out, "--workers", "2", *CLEVR_ARGS,
              env=_kill_env(tmp_path, _victim(clevr_local), always=False))
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "killed").exists(), "the test hook never killed a worker"
    same_output(clevr_local, out)


def test_local_pool_killed_every_time_rejects_that_episode_alone(clevr_input, clevr_local, tmp_path):
    victim = _victim(clevr_local)
    out = tmp_path / "w2"
    res = cli("clevrskills", "--input", clevr_input, "--out", out, "--workers", "2", *CLEVR_ARGS,
              env=_kill_env(tmp_path, victim, always=True))
    assert res.returncode == 3, res.stderr
    m = json.loads((out / "meta" / "manifest.json").read_text())
    (reject,) = m["rejects"]
    assert reject["episode"] == victim and reject["reason"].startswith("worker process died (signal 9, SIGKILL) twice")
    assert m["counts"]["annotated"] == 5


# --------------------------------------------------------------------------- Ray

ray_mark = pytest.mark.ray


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """`ray start --head` on loopback, 2 CPUs, token authentication on; yields (address, env)."""
    pytest.importorskip("ray")
    home = tmp_path_factory.mktemp("rayhome")
    # The token goes to a HOME of its own; the cluster and drivers keep the real HOME (the Vulkan
    # driver for generate lives in ~/.cache) and find the token by RAY_AUTH_TOKEN_PATH.
    subprocess.run([RAY, "get-auth-token", "--generate"], env=_env(HOME=str(home)), check=True, capture_output=True,
                   timeout=120)
    env = _env(RAY_AUTH_TOKEN_PATH=str(home / ".ray" / "auth_token"))
    port = free_port()
    address = f"127.0.0.1:{port}"
    head = subprocess.Popen([RAY, "start", "--head", "--block", "--node-ip-address=127.0.0.1", f"--port={port}",
                             "--num-cpus=2", "--include-dashboard=false", "--disable-usage-stats"],
                            env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 180
        while subprocess.run([RAY, "status", f"--address={address}"], env=env, capture_output=True,
                             timeout=60).returncode != 0:
            assert head.poll() is None, f"ray start failed: {head.stderr.read().decode()[-2000:]}"  # type: ignore[union-attr]
            assert time.monotonic() < deadline, "the Ray cluster did not come up in 180 s"
            time.sleep(2)
        yield address, env
    finally:
        try:
            os.killpg(head.pid, signal.SIGTERM)
            head.wait(60)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            os.killpg(head.pid, signal.SIGKILL)


@ray_mark
def test_clevrskills_embedded_ray_equals_local(clevr_input, clevr_local, tmp_path):
    out = tmp_path / "ray"
    res = cli("clevrskills", "--input", clevr_input, "--out", out, "--executor", "ray", "--workers", "2", *CLEVR_ARGS)
    assert res.returncode == 0, res.stderr
    same_output(clevr_local, out)
    assert json.loads((out / "meta" / "manifest.json").read_text())["run"]["executor"] == "ray"


@ray_mark
def test_clevrskills_on_a_cluster_equals_local(clevr_input, clevr_local, cluster, tmp_path):
    address, env = cluster
    out = tmp_path / "cluster"
    res = cli("clevrskills", "--input", clevr_input, "--out", out, "--executor", "ray", "--ray-address", address,
              *CLEVR_ARGS, env=env)
    assert res.returncode == 0, res.stderr
    same_output(clevr_local, out)


@ray_mark
def test_teleop_on_ray_equals_local(cluster, tmp_path):
    address, env = cluster
    sample = REPO / "data_samples" / "teleop" / "lerobot_v3"
    runs = {"local": ("--workers", "1"), "embedded": ("--executor", "ray", "--workers", "2"),
            "cluster": ("--executor", "ray", "--ray-address", address)}
    for name, args in runs.items():
        res = cli("teleop", "--input", sample, "--out", tmp_path / name, *args, "--quiet", env=env)
        assert res.returncode == 0, f"{name}: {res.stderr}"
    same_output(tmp_path / "local", tmp_path / "embedded")
    same_output(tmp_path / "local", tmp_path / "cluster")


@ray_mark
def test_ray_worker_killed_once_then_every_time(clevr_input, clevr_local, cluster, tmp_path):
    address, env = cluster
    victim = _victim(clevr_local)
    once = tmp_path / "once"
    res = cli("clevrskills", "--input", clevr_input, "--out", once, "--executor", "ray", "--ray-address", address,
              *CLEVR_ARGS, env=env | _kill_env(tmp_path, victim, always=False))
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "killed").exists(), "the test hook never killed a Ray worker"
    same_output(clevr_local, once)

    always = tmp_path / "always"
    (tmp_path / "x").mkdir()
    res = cli("clevrskills", "--input", clevr_input, "--out", always, "--executor", "ray", "--ray-address", address,
              *CLEVR_ARGS, env=env | _kill_env(tmp_path / "x", victim, always=True))
    assert res.returncode == 3, res.stderr
    m = json.loads((always / "meta" / "manifest.json").read_text())
    (reject,) = m["rejects"]
    assert reject["episode"] == victim and reject["reason"].startswith("worker process died"), reject
    assert m["counts"]["annotated"] == 5


@ray_mark
@pytest.mark.sim
def test_libero_on_ray_equals_local(cluster, tmp_path):
    address, env = cluster
    runs = {"local": ("--workers", "1"), "embedded": ("--executor", "ray", "--workers", "2"),
            "cluster": ("--executor", "ray", "--ray-address", address)}
    for name, args in runs.items():
        res = cli("libero", "--out", tmp_path / name, "--boxes", "projection", *args, "--quiet", env=env)
        assert res.returncode == 0, f"{name}: {res.stderr}"
    same_output(tmp_path / "local", tmp_path / "embedded")
    same_output(tmp_path / "local", tmp_path / "cluster")


@ray_mark
@pytest.mark.sim
def test_generate_on_ray_equals_local(cluster, tmp_path):
    address, env = cluster
    gen = ("clevrskills", "generate", "--task", "place-on-top", "--objects", "2", "--demos", "2", "--no-images", "--quiet")
    runs = {"local": ("--workers", "1"), "embedded": ("--executor", "ray", "--workers", "2"),
            "cluster": ("--executor", "ray", "--ray-address", address)}
    for name, args in runs.items():
        res = cli(*gen, "--out", tmp_path / name, *args, env=env)
        assert res.returncode == 0, f"{name}: {res.stderr}"
    same_output(tmp_path / "local", tmp_path / "embedded")
    same_output(tmp_path / "local", tmp_path / "cluster")
