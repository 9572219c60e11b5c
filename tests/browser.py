"""A real browser for the tests: headless Chromium driven over the DevTools protocol.

:func:`open_page` loads a URL in a fresh headless Chromium (the distribution's package, as `.ci/run`
installs it) and returns what a reader's browser saw: console errors, uncaught exceptions, failed
loads, and the values of JavaScript expressions evaluated once the page has loaded (or once a
``wait_for`` expression is true, for pages that render after loading, like MLflow's UI).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["PageVisit", "chromium", "open_page"]


def chromium() -> str | None:
    """The Chromium executable, or None."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


@dataclass
class PageVisit:
    """What loading a page produced."""

    loaded: bool = False
    errors: list[str] = field(default_factory=list)  # console errors, exceptions and failed loads
    values: dict[str, object] = field(default_factory=dict)  # expression -> its value


async def _visit(ws_url: str, url: str, expressions: list[str], wait_for: str | None, patience_s: float) -> PageVisit:
    import aiohttp

    visit = PageVisit()
    ids = iter(range(1, 10**6))
    pending: dict[int, asyncio.Future] = {}
    loaded = asyncio.Event()

    async with aiohttp.ClientSession() as session, session.ws_connect(ws_url, max_msg_size=0) as ws:

        async def reader():
            async for msg in ws:
                data = json.loads(msg.data)
                if "id" in data and data["id"] in pending:
                    pending.pop(data["id"]).set_result(data)
                    continue
                method, params = data.get("method"), data.get("params", {})
                if method == "Page.loadEventFired":
                    loaded.set()
                elif method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
                    text = " ".join(str(a.get("value", a.get("description", ""))) for a in params.get("args", []))
                    visit.errors.append(f"console.{params['type']}: {text}")
                elif method == "Runtime.exceptionThrown":
                    details = params.get("exceptionDetails", {})
                    visit.errors.append(f"exception: {details.get('exception', {}).get('description') or details}")
                elif method == "Log.entryAdded" and params.get("entry", {}).get("level") == "error":
                    entry = params["entry"]
                    visit.errors.append(f"log: {entry.get('text')} {entry.get('url', '')}".strip())
                elif method == "Network.loadingFailed" and not params.get("canceled"):
                    visit.errors.append(f"failed load: {params.get('errorText')} ({params.get('type')})")

        async def call(method: str, **params):
            n = next(ids)
            pending[n] = asyncio.get_running_loop().create_future()
            await ws.send_str(json.dumps({"id": n, "method": method, "params": params}))
            reply = await asyncio.wait_for(pending[n], patience_s)
            if "error" in reply:
                raise RuntimeError(f"{method}: {reply['error']}")
            return reply.get("result", {})

        async def evaluate(expression: str):
            result = await call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
            if "exceptionDetails" in result:
                raise RuntimeError(f"{expression}: {result['exceptionDetails']}")
            return result["result"].get("value")

        task = asyncio.create_task(reader())
        try:
            for domain in ("Page", "Runtime", "Log", "Network"):
                await call(f"{domain}.enable")
            await call("Page.navigate", url=url)
            try:
                await asyncio.wait_for(loaded.wait(), patience_s)
                visit.loaded = True
            except TimeoutError:
                return visit
            if wait_for is not None:
                loop = asyncio.get_running_loop()
                end = loop.time() + patience_s
                while not await evaluate(wait_for) and loop.time() < end:
                    await asyncio.sleep(0.25)
            await asyncio.sleep(0.2)  # late console messages
            for expression in expressions:
                visit.values[expression] = await evaluate(expression)
        finally:
            task.cancel()
    return visit


def open_page(url: str, expressions: list[str] = (), wait_for: str | None = None, patience_s: float = 60) -> PageVisit:
    """Load ``url`` in a fresh headless Chromium; evaluate ``expressions`` after the load (and after
    ``wait_for`` is true or ``patience_s`` has passed). Raises RuntimeError when no Chromium is installed."""
    exe = chromium()
    if exe is None:
        raise RuntimeError("no Chromium on PATH (apt-get install chromium)")
    with tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as profile:
        proc = subprocess.Popen(
            [exe, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--no-default-browser-check",
             "--remote-debugging-port=0", "--remote-debugging-address=127.0.0.1", f"--user-data-dir={profile}",
             "--allow-file-access-from-files", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True,
        )  # fmt: skip
        try:
            port = None
            for line in proc.stderr:
                m = re.search(r"DevTools listening on ws://127\.0\.0\.1:(\d+)/", line)
                if m:
                    port = int(m.group(1))
                    break
            if port is None:
                raise RuntimeError(f"Chromium exited ({proc.wait()}) without a DevTools port")
            return asyncio.run(_page(port, url, list(expressions), wait_for, patience_s))
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)  # the browser and its helper processes
            proc.wait()


async def _page(port: int, url: str, expressions: list[str], wait_for: str | None, patience_s: float) -> PageVisit:
    import aiohttp

    async with aiohttp.ClientSession() as session:
        for _ in range(100):
            async with session.get(f"http://127.0.0.1:{port}/json/list") as resp:
                pages = [t for t in await resp.json(content_type=None) if t.get("type") == "page"]
            if pages:
                break
            await asyncio.sleep(0.1)
        else:
            raise RuntimeError("Chromium opened no page")
    return await _visit(pages[0]["webSocketDebuggerUrl"], url, expressions, wait_for, patience_s)


def file_url(path: Path) -> str:
    return Path(path).resolve().as_uri()
