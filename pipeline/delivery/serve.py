"""Serving a run's folder on this machine, so that the review page's 3D view can read the glb files.

Browsers refuse ``fetch`` from a page opened from disk; any static http server fixes that. This
one binds to 127.0.0.1 only, serves files read-only (GET and HEAD), lists no folders and logs
nothing. ``ganhead review OUT`` runs it; the browser test uses it too.
"""

from __future__ import annotations

import functools
import http.server
from pathlib import Path
from typing import Any


class _Handler(http.server.SimpleHTTPRequestHandler):
    def list_directory(self, path: Any) -> None:  # a folder is not a page of the review
        self.send_error(404, "no listing")
        return None

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - the base class's name
        pass


class _Server(http.server.ThreadingHTTPServer):
    daemon_threads = True

    def handle_error(self, request: Any, client_address: Any) -> None:
        pass  # a browser that drops a connection (a cancelled load) is not the server's error


def make_server(folder: str | Path, port: int = 0, host: str = "127.0.0.1") -> http.server.ThreadingHTTPServer:
    """A threading http server for ``folder`` on ``host:port`` (port 0: any free one); not started.

    Raises:
        OSError: the port cannot be bound (in use, or not allowed).
    """
    handler = functools.partial(_Handler, directory=str(folder))
    return _Server((host, port), handler)


def server_url(server: http.server.ThreadingHTTPServer) -> str:
    """``http://HOST:PORT/`` of a server made by `make_server`."""
    host, port = server.server_address[:2]
    return f"http://{host}:{port}/"
