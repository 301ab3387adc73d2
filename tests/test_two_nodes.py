"""A real multi-node run on this machine: a Ray head and a second node on loopback, token
authentication on, each with its own temp dir, writing to a loopback S3 (moto); the second node is
SIGKILLed mid-run and the run still finishes with the bytes of a local run.

Everything is a subprocess of its own process group (the cluster's nodes, moto, the CLI), so the
teardown kills exactly what the test started (never `ray stop --force`, which stops every Ray on
the machine).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from annotate.synth.teleop_many import make_dataset
from helpers_s3 import BUCKET, moto_s3
from helpers_ports import free_port
from output_equality import same_output

REPO = Path(__file__).resolve().parents[1]
RAY = Path(sys.executable).parent / "ray"
TELEOP = ("--images", "none", "--fps-out", "2", "--max-gap-s", "1", "--gripper-open-value", "1",
          "--gripper-closed-value", "0", "--file-mb", "0.05", "--quiet")

pytestmark = pytest.mark.ray


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("HYT_TEST_", "RAY_ADDRESS", "AWS_"))}
    env.pop("PYTHONHASHSEED", None)
    # Multi-node needs Ray's cluster mode (RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 refuses a second
    # node); every node is started on --node-ip-address=127.0.0.1 and the driver connects to
    # 127.0.0.1, which is also the address Ray sees itself at from there: all traffic stays on loopback.
    return env | {"PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]), "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "1", "RAY_USAGE_STATS_ENABLED": "0"} | extra


def _start(args: list[str], env: dict[str, str]) -> subprocess.Popen[bytes]:
    return subprocess.Popen([str(RAY), "start", "--block", "--node-ip-address=127.0.0.1", "--disable-usage-stats",
                             "--object-store-memory=150000000", *args], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _kill(proc: subprocess.Popen[bytes], sig: int = signal.SIGKILL) -> None:
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        pass
    try:
        proc.wait(60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def _nodes_alive(address: str, env: dict[str, str]) -> int:
    res = subprocess.run([str(RAY), "status", f"--address={address}"], env=env, capture_output=True, text=True, timeout=60)
    if res.returncode != 0:
        return 0
    active = res.stdout.split("Active:", 1)[-1].split("Pending:", 1)[0]
    return sum(1 for line in active.splitlines() if line.strip().startswith("1 node_"))


def _staged(env: dict[str, str], prefix: str) -> int:
    import pyarrow.fs as pafs

    fs = pafs.S3FileSystem(endpoint_override=env["AWS_ENDPOINT_URL"], access_key="testing", secret_key="testing",
                           region="us-east-1")
    sel = pafs.FileSelector(f"{BUCKET}/{prefix}/.staging/episodes", allow_not_found=True)
    return sum(1 for i in fs.get_file_info(sel) if i.path.endswith(".json"))


def _download(env: dict[str, str], prefix: str, to: Path) -> Path:
    import pyarrow.fs as pafs

    fs = pafs.S3FileSystem(endpoint_override=env["AWS_ENDPOINT_URL"], access_key="testing", secret_key="testing",
                           region="us-east-1")
    root = f"{BUCKET}/{prefix}"
    for info in fs.get_file_info(pafs.FileSelector(root, recursive=True)):
        if info.type == pafs.FileType.File:
            target = to / info.path[len(root) + 1:]
            target.parent.mkdir(parents=True, exist_ok=True)
            with fs.open_input_stream(info.path) as src:
                target.write_bytes(src.read())
    return to


def _refuses_a_wrong_token(address: str, env: dict[str, str], home: Path) -> None:
    """Token authentication is on: a client holding another token is not served."""
    wrong = home / "wrong_token"
    wrong.write_text("f" * 64)
    try:
        res = subprocess.run([str(RAY), "status", f"--address={address}"], env={**env, "RAY_AUTH_TOKEN_PATH": str(wrong)},
                             capture_output=True, text=True, timeout=60)
    except subprocess.TimeoutExpired:
        return  # never answered: refused
    assert res.returncode != 0, f"the cluster answered a client with the wrong token: {res.stdout[-500:]}"


def test_two_node_cluster_on_s3_loses_a_node_mid_run_and_gives_the_local_bytes(tmp_path):
    pytest.importorskip("ray")
    src = make_dataset(tmp_path / "in", 400)
    local = tmp_path / "local"
    res = subprocess.run([sys.executable, "-c", "from cli import main; main()", "teleop", "--input", str(src), "--out",
                          str(local), "--workers", "1", *TELEOP], cwd=REPO, env=_env(), capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr

    home = tmp_path / "rayhome"
    home.mkdir()
    # Short temp dirs of their own: Ray's socket paths must stay under 107 bytes.
    temp = Path(tempfile.mkdtemp(prefix="hyt-2n-", dir="/tmp"))
    subprocess.run([str(RAY), "get-auth-token", "--generate"], env=_env(HOME=str(home)), check=True,
                   capture_output=True, timeout=120)
    with moto_s3() as s3:
        # Both nodes get the S3 endpoint and credentials in the environment `ray start` runs in:
        # Ray workers inherit it, nothing is forwarded by the driver.
        env = _env(RAY_AUTH_MODE="token", RAY_AUTH_TOKEN_PATH=str(home / ".ray" / "auth_token"), **s3)
        port = free_port()
        address = f"127.0.0.1:{port}"
        head = _start(["--head", f"--port={port}", "--num-cpus=1", "--include-dashboard=false",
                       f"--temp-dir={temp / 'head'}"], env)
        second = None
        try:
            deadline = time.monotonic() + 180
            while _nodes_alive(address, env) < 1:
                assert head.poll() is None, f"ray start --head failed: {head.stderr.read().decode()[-2000:]}"  # type: ignore[union-attr]
                assert time.monotonic() < deadline, "the head did not come up in 180 s"
                time.sleep(2)
            second = _start([f"--address={address}", "--num-cpus=1", f"--temp-dir={temp / 'node2'}"], env)
            while _nodes_alive(address, env) < 2:
                assert second.poll() is None, f"ray start --address failed: {second.stderr.read().decode()[-2000:]}"  # type: ignore[union-attr]
                assert time.monotonic() < deadline, "the second node did not join in 180 s"
                time.sleep(2)

            _refuses_a_wrong_token(address, env, home)
            run = subprocess.Popen([sys.executable, "-c", "from cli import main; main()", "teleop", "--input", str(src),
                                    "--out", f"s3://{BUCKET}/two-nodes", "--executor", "ray", "--ray-address", address,
                                    *TELEOP], cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                   text=True, start_new_session=True)
            try:
                deadline = time.monotonic() + 300
                while _staged(env, "two-nodes") < 60:
                    assert run.poll() is None, f"the run ended before the node was killed: {run.communicate()[1][-3000:]}"
                    assert time.monotonic() < deadline, "no episode was staged in 300 s"
                    time.sleep(0.3)
                _kill(second)  # the second node's raylet and its workers, mid-run
                killed_at = _staged(env, "two-nodes")
                out, err = run.communicate(timeout=900)
            finally:
                if run.poll() is None:
                    _kill(run)  # type: ignore[arg-type]
            assert run.returncode == 0, err[-4000:]
            assert killed_at < 400, "the run had staged everything before the node died"
            workers_logs = list((temp / "node2").rglob("python-core-worker-*.log"))
            assert workers_logs, "no Ray worker ever ran on the second node"
            remote = _download(s3, "two-nodes", tmp_path / "remote")
        finally:
            if second is not None and second.poll() is None:
                _kill(second)
            _kill(head, signal.SIGTERM)
            shutil.rmtree(temp, ignore_errors=True)
    same_output(local, remote)
    manifest = json.loads((remote / "meta/manifest.json").read_text())
    assert manifest["run"]["executor"] == "ray" and manifest["counts"]["annotated"] == 400
