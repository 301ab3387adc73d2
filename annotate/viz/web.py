"""Serve the web viewer from the wheel for one .rrd, on 127.0.0.1 only, with nothing sent out.

Two things the Python SDK's `serve_grpc` / `serve_web_viewer` do not allow: they listen on
0.0.0.0 (every interface, so anyone on the network can read the recording), and the viewer page
itself, once in a browser, fetches Google fonts, GitHub's release API and Rerun's analytics
endpoint. So annotate runs the `rerun` executable with `--bind 127.0.0.1` (data server and
viewer files, analytics off: see offline.py), and puts a small front server on the user's port
that passes the viewer files through with a Content-Security-Policy allowing connections only to
itself and the local data server. The browser then refuses every outside request the page makes,
whatever the wasm viewer was built to do.
"""

from __future__ import annotations

import http.client
import subprocess
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from types import TracebackType
from urllib.parse import quote

from annotate.viz.offline import RerunUnavailable, free_port, offline_env, rerun_binary, wait_for_port

HOST = "127.0.0.1"
_PASS_HEADERS = ("content-type", "rerun-final-length", "cache-control")


def content_security_policy(grpc_port: int) -> str:
    """The page may load only its own files and talk only to the local data server."""
    return "; ".join([
        "default-src 'none'",
        "script-src 'self' 'unsafe-inline' 'wasm-unsafe-eval'",
        "style-src 'self' 'unsafe-inline'",
        "img-src 'self' data: blob:",
        "font-src 'self' data:",
        f"connect-src 'self' http://{HOST}:{grpc_port}",
        "worker-src 'self' blob:",
        "manifest-src 'self'",
        "base-uri 'none'",
        "form-action 'none'",
        "frame-ancestors 'none'",
    ])


def viewer_url(port: int, grpc_port: int) -> str:
    """The page address that makes the viewer open the local recording (and not persist
    its layout in the browser, so each `annotate view` shows its own blueprint)."""
    data = quote(f"rerun+http://{HOST}:{grpc_port}/proxy", safe="")
    return f"http://{HOST}:{port}/?url={data}&persist=0"


class _Cache:
    """Viewer files fetched once from the local rerun web server (the wasm is tens of MB)."""

    def __init__(self, backend_port: int) -> None:
        self.backend_port = backend_port
        self.files: dict[str, tuple[int, list[tuple[str, str]], bytes]] = {}
        self.lock = threading.Lock()

    def get(self, path: str) -> tuple[int, list[tuple[str, str]], bytes]:
        path = path.split("?", 1)[0] or "/"
        with self.lock:
            if path in self.files:
                return self.files[path]
        conn = http.client.HTTPConnection(HOST, self.backend_port, timeout=60)
        try:
            conn.request("GET", path)
            response = conn.getresponse()
            body = response.read()
            headers = [(k, v) for k, v in response.getheaders() if k.lower() in _PASS_HEADERS]
            entry = (response.status, headers, body)
        finally:
            conn.close()
        if entry[0] == 200:
            with self.lock:
                self.files[path] = entry
        return entry


def _handler(cache: _Cache, policy: str) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 (the http.server naming)
            try:
                status, headers, body = cache.get(self.path)
            except OSError as exc:
                self.send_error(502, f"rerun web server unreachable: {exc}")
                return
            self.send_response(status)
            for key, value in headers:
                self.send_header(key, value)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Content-Security-Policy", policy)
            self.send_header("X-Content-Type-Options", "nosniff")
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, format: str, *args: object) -> None:
            """Quiet: the terminal shows the URL and errors, not every request."""

    return Handler


class WebViewer:
    """The web viewer for one .rrd at http://127.0.0.1:<port>/, until closed."""

    def __init__(self, rrd: Path, port: int, grpc_port: int | None = None, log_file: Path | None = None) -> None:
        self.rrd = Path(rrd)
        self.port = port
        self.grpc_port = grpc_port or free_port()
        self.log_file = log_file
        self._backend: subprocess.Popen[bytes] | None = None
        self._front: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return viewer_url(self.port, self.grpc_port)

    def start(self, timeout_s: float = 60.0) -> str:
        """Start the data server, the viewer files and the front server; return the page URL."""
        backend_port = free_port()
        try:
            front = ThreadingHTTPServer((HOST, self.port), _handler(_Cache(backend_port),
                                                                    content_security_policy(self.grpc_port)))
        except OSError as exc:
            raise RerunUnavailable(f"cannot listen on {HOST}:{self.port} ({exc.strerror}); "
                                   f"choose another --port") from None
        front.daemon_threads = True
        self._front = front
        log = open(self.log_file, "ab") if self.log_file else subprocess.DEVNULL
        try:
            self._backend = subprocess.Popen(
                [str(rerun_binary()), "--serve-web", "--bind", HOST, "--port", str(self.grpc_port),
                 "--web-viewer-port", str(backend_port), str(self.rrd)],
                env=offline_env(), stdin=subprocess.DEVNULL, stdout=log, stderr=log,
            )
        finally:
            if log is not subprocess.DEVNULL:
                log.close()
        try:
            wait_for_port(self.grpc_port, self._backend, timeout_s, "the rerun data server")
            wait_for_port(backend_port, self._backend, timeout_s, "the rerun web-viewer server")
        except RerunUnavailable:
            self.close()
            raise
        self._thread = threading.Thread(target=front.serve_forever, name="annotate-view-web", daemon=True)
        self._thread.start()
        return self.url

    def wait(self) -> int:
        """Block until the rerun server exits (or Ctrl-C); return its exit status."""
        assert self._backend is not None, "start() first"
        while self._backend.poll() is None:
            time.sleep(0.2)
        return int(self._backend.returncode)

    def close(self) -> None:
        if self._front is not None:
            if self._thread is not None:
                self._front.shutdown()
            self._front.server_close()
            self._front = None
        if self._backend is not None and self._backend.poll() is None:
            self._backend.terminate()
            try:
                self._backend.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._backend.kill()
                self._backend.wait()
        self._backend = None

    def __enter__(self) -> WebViewer:
        self.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
