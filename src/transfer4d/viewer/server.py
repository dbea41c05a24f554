"""A small static HTTP server for a run's output folder, on 127.0.0.1 only (``t4d view``)."""

from __future__ import annotations

import errno
import functools
import logging
import os
import threading
import webbrowser
from collections.abc import Callable
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from transfer4d.errors import InputError

log = logging.getLogger(__name__)

HOST = "127.0.0.1"
DEFAULT_PORT = 8765
ALLOWED_HOSTS = ("127.0.0.1", "localhost", "::1")


class _Handler(SimpleHTTPRequestHandler):
    """Serves files of one folder; no directory listings; no caching (a rerun's data shows on reload)."""

    extensions_map = {
        **SimpleHTTPRequestHandler.extensions_map,
        ".js": "text/javascript",
        ".glb": "model/gltf-binary",
    }

    def _host_allowed(self) -> bool:
        """The Host header names this machine (127.0.0.1, localhost or ::1): a page of another site that makes the
        browser resolve its own name to 127.0.0.1 (DNS rebinding) gets 403, not the run's files."""
        host = (self.headers.get("Host") or "").strip().lower()
        if host.startswith("["):  # [::1]:port
            name = host[1 : host.find("]")] if "]" in host else host
        else:
            name = host.rsplit(":", 1)[0] if host.count(":") == 1 else host
        return name in ALLOWED_HOSTS

    def do_GET(self):
        if not self._host_allowed():
            self.send_error(403, "Forbidden: the viewer answers requests for 127.0.0.1 or localhost only")
            return
        super().do_GET()

    def do_HEAD(self):
        if not self._host_allowed():
            self.send_error(403, "Forbidden: the viewer answers requests for 127.0.0.1 or localhost only")
            return
        super().do_HEAD()

    def list_directory(self, path):
        self.send_error(404, "Not found")
        return None

    def end_headers(self):
        self.send_header("Cache-Control", "no-store")
        super().end_headers()

    def log_message(self, format, *args):  # noqa: A002 (signature of the base class)
        log.debug("%s %s", self.address_string(), format % args)


def make_server(
    out_dir: str | os.PathLike, *, port: int = DEFAULT_PORT, host: str = HOST
) -> ThreadingHTTPServer:
    """An HTTP server for ``out_dir`` bound to ``host:port`` (port 0 = any free port); not yet serving.

    Raises ``InputError`` if the folder does not exist or the port is taken.
    """
    out = Path(out_dir)
    if not out.is_dir():
        raise InputError(f"{out}: no such output folder")
    handler = functools.partial(_Handler, directory=str(out.resolve()))
    try:
        server = ThreadingHTTPServer((host, port), handler)
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise InputError(f"port {port}: already in use; pass --port N (0 = any free port)") from None
        raise
    server.daemon_threads = True
    return server


def server_url(server: ThreadingHTTPServer) -> str:
    host, port = server.server_address[:2]
    return f"http://{host}:{port}/"


def start_server(out_dir: str | os.PathLike, *, port: int = 0) -> tuple[ThreadingHTTPServer, str]:
    """Serve ``out_dir`` from a background thread; returns the server (call ``shutdown()``) and its URL."""
    server = make_server(out_dir, port=port)
    threading.Thread(target=server.serve_forever, name="t4d-view", daemon=True).start()
    return server, server_url(server)


def serve(
    out_dir: str | os.PathLike,
    *,
    port: int = DEFAULT_PORT,
    open_browser: bool = True,
    on_ready: Callable[[str], None] | None = None,
) -> None:
    """Serve ``out_dir`` at ``http://127.0.0.1:port/`` until Ctrl-C.

    on_ready     : called with the URL once the socket is bound (the CLI prints it)
    open_browser : open the user's browser on the URL
    """
    server = make_server(out_dir, port=port)
    url = server_url(server)
    if on_ready is not None:
        on_ready(url)
    if open_browser:
        threading.Timer(0.3, webbrowser.open, args=(url,)).start()
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        log.info("viewer server stopped")
    finally:
        server.server_close()
