"""A real S3 endpoint on loopback for tests and benchmarks: moto's server (the `test` extra).

`moto_s3()` starts `moto_server` on 127.0.0.1 on a free port in its own process group, waits
until it answers, creates the bucket, and yields the environment a child `annotate` needs
(pyarrow reads AWS_ENDPOINT_URL and the dummy credentials from it). Teardown kills the process
group, so nothing is left running.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from helpers_ports import free_port

BUCKET = "hyt-test"
MOTO = Path(sys.executable).parent / "moto_server"



@contextmanager
def moto_s3(bucket: str = BUCKET) -> Iterator[dict[str, str]]:
    if not MOTO.exists():
        raise RuntimeError(f"{MOTO} not found: pip install 'moto[server]' (the test extra)")
    port = free_port()
    proc = subprocess.Popen([str(MOTO), "-H", "127.0.0.1", "-p", str(port)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    endpoint = f"http://127.0.0.1:{port}"
    try:
        deadline = time.time() + 60
        while True:
            try:
                urllib.request.urlopen(endpoint, timeout=2).read()
                break
            except OSError:
                if time.time() > deadline or proc.poll() is not None:
                    raise RuntimeError(f"moto_server did not start on {endpoint}") from None
                time.sleep(0.2)
        env = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing", "AWS_DEFAULT_REGION": "us-east-1",
               "AWS_ENDPOINT_URL": endpoint, "AWS_EC2_METADATA_DISABLED": "true"}
        req = urllib.request.Request(f"{endpoint}/{bucket}", method="PUT")  # create the bucket (S3 REST)
        urllib.request.urlopen(req, timeout=10).read()
        yield env
    finally:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
