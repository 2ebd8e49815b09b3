"""A real headless browser for tests: Debian's ``chromium`` driven over the DevTools protocol (CDP).

`Chromium` starts ``chromium --headless`` with ``--remote-debugging-port=0`` (it writes the port
it chose to ``DevToolsActivePort`` in its profile folder), connects to the first page's
websocket (``websocket-client``) and records every console message, uncaught exception and
failed load, so a test can assert that a page produced none. WebGL runs on SwiftShader (CPU).
`serve` serves a folder on 127.0.0.1 for the length of a ``with`` block (pages that ``fetch``
local files need http, not ``file://``).
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import shutil
import subprocess
import tempfile
import threading
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pipeline.testing.tools import missing_tool

BROWSERS = ("chromium", "chromium-browser")


def chromium_path() -> str:
    """The chromium executable (``$GANHEAD_CHROMIUM`` or on PATH); fails under CI, skips elsewhere."""
    configured = os.environ.get("GANHEAD_CHROMIUM")
    for name in ([configured] if configured else []) + list(BROWSERS):
        found = shutil.which(name)
        if found:
            return found
    missing_tool("no chromium on PATH: run `bash .ci/setup_apt.sh` (Debian's chromium package)")
    raise AssertionError("unreachable")


@contextlib.contextmanager
def serve(folder: str | Path) -> Iterator[str]:
    """Serve ``folder`` read-only over http on 127.0.0.1; yields the base URL (``http://127.0.0.1:PORT/``)."""
    from pipeline.delivery.serve import make_server, server_url

    server = make_server(folder)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield server_url(server)
    finally:
        server.shutdown()
        server.server_close()
        thread.join(timeout=5)


class Chromium:
    """One headless chromium with one page, driven over CDP. Use as a context manager.

    Attributes:
        console: every console message and exception as ``{"level", "text"}`` (levels:
            ``log``, ``info``, ``warning``, ``error``; exceptions and failed loads are ``error``).
    """

    def __init__(self, width: int = 1400, height: int = 1000, timeout_s: float = 60.0) -> None:
        self.width, self.height, self.timeout_s = width, height, timeout_s
        self.console: list[dict[str, str]] = []
        self._next_id = 0
        self._proc: subprocess.Popen | None = None
        self._profile: tempfile.TemporaryDirectory | None = None
        self._ws: Any = None

    def __enter__(self) -> Chromium:
        try:
            import websocket
        except ImportError:
            missing_tool("websocket-client is not installed: pip install -e '.[test]'")
        exe = chromium_path()
        self._profile = tempfile.TemporaryDirectory(prefix="ganhead-chromium-")
        profile = Path(self._profile.name)
        args = [
            exe,
            "--headless=new",
            "--no-sandbox",  # CI runs as root, where chromium's sandbox refuses to start
            "--disable-gpu-sandbox",
            "--disable-dev-shm-usage",  # containers often have a tiny /dev/shm
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",  # WebGL on the CPU (no GPU in CI)
            "--no-first-run",
            "--no-default-browser-check",
            "--disable-extensions",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--metrics-recording-only",
            "--hide-scrollbars",
            "--mute-audio",
            f"--user-data-dir={profile}",
            "--remote-debugging-port=0",
            f"--window-size={self.width},{self.height}",
            "about:blank",
        ]
        self._proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        port_file = profile / "DevToolsActivePort"
        deadline = time.monotonic() + self.timeout_s
        while not port_file.is_file() or not port_file.read_text().strip():
            if self._proc.poll() is not None:
                raise RuntimeError(f"chromium exited ({self._proc.returncode}): {self._proc.stderr.read()[-2000:]}")
            if time.monotonic() > deadline:
                raise TimeoutError("chromium did not open its DevTools port")
            time.sleep(0.1)
        port = int(port_file.read_text().split()[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as resp:
            pages = [t for t in json.loads(resp.read()) if t.get("type") == "page"]
        self._ws = websocket.create_connection(pages[0]["webSocketDebuggerUrl"], timeout=self.timeout_s)
        for domain in ("Page", "Runtime", "Log", "Network"):
            self.send(f"{domain}.enable")
        self.send(
            "Emulation.setDeviceMetricsOverride",
            width=self.width,
            height=self.height,
            deviceScaleFactor=1,
            mobile=False,
        )
        return self

    def __exit__(self, *exc: object) -> None:
        if self._ws is not None:
            with contextlib.suppress(Exception):
                self._ws.close()
        if self._proc is not None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        if self._profile is not None:  # Chromium's helper processes may still be writing its profile
            for attempt in range(5):
                try:
                    self._profile.cleanup()
                    break
                except OSError:
                    time.sleep(0.2 * (attempt + 1))
            else:
                shutil.rmtree(self._profile.name, ignore_errors=True)

    # ------------------------------------------------------------------------------ protocol

    def _event(self, msg: dict[str, Any]) -> None:
        method, params = msg.get("method"), msg.get("params", {})
        if method == "Runtime.consoleAPICalled":
            text = " ".join(str(a.get("value", a.get("description", ""))) for a in params.get("args", []))
            level = {"warn": "warning"}.get(params.get("type", "log"), params.get("type", "log"))
            self.console.append({"level": level, "text": text})
        elif method == "Runtime.exceptionThrown":
            details = params.get("exceptionDetails", {})
            text = details.get("exception", {}).get("description") or details.get("text", "exception")
            self.console.append({"level": "error", "text": text})
        elif method == "Log.entryAdded":
            entry = params.get("entry", {})
            text = f"{entry.get('text')} {entry.get('url', '')}"
            self.console.append({"level": entry.get("level", "info"), "text": text})
        elif method == "Network.loadingFailed" and not params.get("canceled"):
            self.console.append({"level": "error", "text": f"load failed: {params.get('errorText')}"})

    def send(self, method: str, **params: Any) -> dict[str, Any]:
        """Send one CDP command and return its result (events that arrive meanwhile are recorded)."""
        self._next_id += 1
        ident = self._next_id
        self._ws.send(json.dumps({"id": ident, "method": method, "params": params}))
        while True:
            msg = json.loads(self._ws.recv())
            if msg.get("id") == ident:
                if "error" in msg:
                    raise RuntimeError(f"CDP {method}: {msg['error']}")
                return msg.get("result", {})
            self._event(msg)

    def evaluate(self, expression: str) -> Any:
        """The value of a JS expression in the page (promises awaited)."""
        result = self.send("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in result:
            details = result["exceptionDetails"]
            raise RuntimeError(f"JS: {details.get('exception', {}).get('description') or details.get('text')}")
        return result.get("result", {}).get("value")

    def wait_for(self, expression: str, timeout_s: float | None = None) -> Any:
        """Poll a JS expression until it is truthy; returns its value."""
        deadline = time.monotonic() + (timeout_s or self.timeout_s)
        while True:
            value = self.evaluate(expression)
            if value:
                return value
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out waiting for {expression}")
            time.sleep(0.1)

    def navigate(self, url: str) -> None:
        """Open ``url`` and wait until the document has loaded."""
        self.send("Page.navigate", url=url)
        self.wait_for("document.readyState === 'complete'")

    def screenshot(self, path: str | Path) -> Path:
        """Write a PNG of the viewport to ``path``."""
        data = self.send("Page.captureScreenshot", format="png")["data"]
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(base64.b64decode(data))
        return path

    def errors(self) -> list[str]:
        """Every error-level console message, exception and failed load so far."""
        return [m["text"] for m in self.console if m["level"] == "error"]
