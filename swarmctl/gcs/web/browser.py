"""A headless Chromium for pictures of the map (the demo's screenshot) and for its tests.

Playwright drives the system's Chromium (Debian's ``chromium``; ``SWARMCTL_CHROMIUM``
names another): Playwright's own browser download is not needed, nor reachable on a field
machine. The flags keep Chromium off the network: no background or update traffic.
"""

from __future__ import annotations

import asyncio
import os
import shutil
from pathlib import Path

CHROMIUM_ARGS = [
    "--no-sandbox",  # as root in CI and containers
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
VIEWPORT = {"width": 1400, "height": 850}


class BrowserMissing(RuntimeError):
    """No Chromium or no Playwright here: one line saying what to install."""


def find_chromium() -> str | None:
    named = os.environ.get("SWARMCTL_CHROMIUM")
    if named:
        return named if Path(named).is_file() else None
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if found := shutil.which(name):
            return found
    return None


def launch_options() -> dict[str, object]:
    chromium = find_chromium()
    if chromium is None:
        raise BrowserMissing(
            "no Chromium found (apt-get install chromium, or set SWARMCTL_CHROMIUM)"
        )
    return {"executable_path": chromium, "args": CHROMIUM_ARGS, "headless": True}


MAP_READY = "window.swarmMap && window.swarmMap.frame() !== null"


async def until(page, expression: str, timeout_s: float = 20.0) -> None:
    """Wait until a JavaScript expression holds on the page, by polling it. Playwright's
    own wait_for_function evaluates strings with eval, which the map's content policy
    forbids (rightly): this keeps the policy on while waiting."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not await page.evaluate(f"() => Boolean({expression})"):
        if loop.time() > deadline:
            raise TimeoutError(f"not within {timeout_s:g} s: {expression}")
        await asyncio.sleep(0.05)


class Camera:
    """A headless page kept open on the map, so that a picture is taken the moment it is
    asked for. ``start`` launches Chromium (seconds of CPU on every core: do it before
    the fleet flies), ``open`` shows the map in it."""

    def __init__(self, timeout_s: float = 30.0):
        self.timeout_ms = timeout_s * 1000
        self._pw = self._browser = self._page = None

    async def start(self) -> None:
        try:
            from playwright.async_api import async_playwright
        except ImportError:
            raise BrowserMissing("Playwright is not installed (pip install playwright)") from None
        options = launch_options()
        self._pw = await async_playwright().start()
        self._browser = await self._pw.chromium.launch(**options, timeout=self.timeout_ms)

    async def open(self, url: str) -> None:
        if self._browser is None:
            raise BrowserMissing("the camera's Chromium is not started")
        self._page = await self._browser.new_page(viewport=VIEWPORT)
        # ?still: one drawing per server frame, no motion between them: the page must not
        # take the CPU the fleet it watches needs (the demo flies on this same machine)
        await self._page.goto(f"{url}?still", timeout=self.timeout_ms)
        await until(self._page, MAP_READY, self.timeout_ms / 1000)

    async def snap(self, path: Path) -> Path:
        if self._page is None:
            raise BrowserMissing("the map's page is not open")
        await self._page.screenshot(path=str(path), timeout=self.timeout_ms)
        return path

    async def close(self) -> None:
        if self._browser is not None:
            await self._browser.close()
        if self._pw is not None:
            await self._pw.stop()
        self._pw = self._browser = self._page = None
