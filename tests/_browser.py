"""A real headless Chromium driven over the Chrome DevTools Protocol (its WebSocket, with the websockets client).

Debian's ``chromium`` (``apt-get install chromium``) runs with SwiftShader, a
software WebGL, so a page's three.js canvas renders with no GPU and no display.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import os
import shutil
import signal
import subprocess
import tempfile
import urllib.request
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

CHROMIUM = ("chromium", "chromium-browser", "google-chrome")
FLAGS = (
    "--headless",
    "--no-sandbox",  # the tests run as root in CI
    "--disable-gpu",
    "--use-angle=swiftshader",  # software WebGL
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--no-default-browser-check",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-extensions",
    "--mute-audio",
    "--hide-scrollbars",
    "--remote-debugging-port=0",
)


def chromium_path() -> str:
    """The browser's executable; fails (no skip) with the line that installs it."""
    for name in CHROMIUM:
        found = shutil.which(name)
        if found:
            return found
    raise AssertionError("no chromium for the live view's browser test: apt-get install chromium")


class Page:
    """One page target: ``call`` sends a DevTools command and returns its result."""

    def __init__(self, ws: Any) -> None:
        self._ws = ws
        self._next = 0

    async def call(self, method: str, **params: Any) -> dict[str, Any]:
        self._next += 1
        ident = self._next
        await self._ws.send(json.dumps({"id": ident, "method": method, "params": params}))
        while True:
            reply = json.loads(await self._ws.recv())
            if reply.get("id") == ident:
                if "error" in reply:
                    raise AssertionError(f"DevTools {method}: {reply['error']}")
                return dict(reply.get("result", {}))

    async def evaluate(self, expression: str) -> Any:
        """The value of a JavaScript expression in the page (JSON-serialisable values)."""
        result = await self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        if "exceptionDetails" in result:
            raise AssertionError(f"page raised: {result['exceptionDetails']}")
        return result["result"].get("value")

    async def screenshot(self) -> bytes:
        """A PNG of the viewport."""
        return base64.b64decode((await self.call("Page.captureScreenshot", format="png"))["data"])

    async def wait_for(self, expression: str, what: str, timeout: float = 15.0) -> Any:
        """Poll ``expression`` until it is truthy; its value. Fails naming ``what`` after ``timeout`` s."""
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout
        while True:
            value = await self.evaluate(expression)
            if value:
                return value
            if loop.time() > end:
                raise AssertionError(f"timed out after {timeout} s waiting for {what} (last value {value!r})")
            await asyncio.sleep(0.05)


@contextlib.asynccontextmanager
async def browser_page(width: int = 1000, height: int = 620) -> AsyncIterator[Page]:
    """A fresh headless Chromium (its own profile in a temporary folder) and its first page."""
    from websockets.asyncio.client import connect

    exe = chromium_path()
    with tempfile.TemporaryDirectory(prefix="axisbridge-chromium-", ignore_cleanup_errors=True) as profile:
        proc = subprocess.Popen(
            [exe, *FLAGS, f"--user-data-dir={profile}", f"--window-size={width},{height}", "about:blank"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,  # its helper processes share the group ended below
        )
        try:
            port_file = Path(profile) / "DevToolsActivePort"
            loop = asyncio.get_running_loop()
            end = loop.time() + 20
            while not (port_file.is_file() and port_file.read_text().strip()):
                if proc.poll() is not None:
                    raise AssertionError(f"{exe} exited with {proc.returncode} before it opened DevTools")
                if loop.time() > end:
                    raise AssertionError(f"{exe} opened no DevTools port in 20 s")
                await asyncio.sleep(0.05)
            port = int(port_file.read_text().split()[0])
            targets = await asyncio.to_thread(_json, f"http://127.0.0.1:{port}/json/list")
            page = next(t for t in targets if t.get("type") == "page")
            async with connect(page["webSocketDebuggerUrl"], max_size=None, open_timeout=20) as ws:
                tab = Page(ws)
                await tab.call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1, mobile=False)
                yield tab
        finally:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)  # the browser's own helpers (its process group), if any outlived it


def _json(url: str) -> Any:
    with urllib.request.urlopen(url, timeout=10) as reply:
        return json.load(reply)
