"""A real browser for the map's tests: Playwright driving the system's Chromium, and the
``swarmctl gcs web`` server as the operator starts it (a process, ended by its handle)."""

from __future__ import annotations

import contextlib
import os
import selectors
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from swarmctl.gcs.web.browser import MAP_READY, VIEWPORT, BrowserMissing, launch_options

REPO = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def chromium() -> Iterator[object]:
    """A headless Chromium (Playwright's sync API). Without one the test is skipped with
    how to install it, unless SWARMCTL_REQUIRE_BROWSER is set (CI): then it fails."""
    try:
        options = launch_options()
        from playwright.sync_api import sync_playwright
    except (BrowserMissing, ImportError) as err:
        if os.environ.get("SWARMCTL_REQUIRE_BROWSER"):
            pytest.fail(f"browser tests need Chromium and Playwright: {err}")
        pytest.skip(f"browser tests need Chromium and Playwright: {err}")
    with sync_playwright() as pw:
        browser = pw.chromium.launch(**options, timeout=60_000)
        try:
            yield browser
        finally:
            browser.close()


def open_map(browser, url: str):
    """A page on the map, under its own content policy, once it has drawn its first frame.
    ``page.errors`` collects what the page's console reports as errors (an exception, a
    policy violation, a missing file)."""
    page = browser.new_page(viewport=VIEWPORT)
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.goto(url)
    until(page, MAP_READY)
    page.errors = errors  # type: ignore[attr-defined]
    return page


def until(page, expression: str, timeout: float = 20_000) -> None:
    """Wait (``timeout`` ms) until a JavaScript expression holds, by polling: Playwright's
    wait_for_function needs eval, which the map's content policy forbids."""
    deadline = time.monotonic() + timeout / 1000
    while not page.evaluate(f"() => Boolean({expression})"):
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout / 1000:g} s: {expression}")
        time.sleep(0.05)


def drone_table(page) -> dict[int, dict[str, str]]:
    """The side panel's drone rows: id -> column texts."""
    rows = page.eval_on_selector_all(
        "#drones tbody tr",
        "rows => rows.map(r => Array.from(r.cells).map(c => c.textContent))",
    )
    names = ["id", "ch", "phase", "mode", "batt", "age", "x", "y", "status"]
    return {int(r[0]): dict(zip(names, r, strict=True)) for r in rows}


def click_world(page, x: float, y: float) -> None:
    """Click the map at swarm-frame point (x, y), through the page's own transform."""
    px, py = page.evaluate("([x, y]) => window.swarmMap.toScreen(x, y)", [x, y])
    page.mouse.click(px, py)


@contextlib.contextmanager
def map_server(*args: str, timeout_s: float = 60.0) -> Iterator[str]:
    """``swarmctl gcs ... web ARGS --listen 127.0.0.1:0``; yields the URL it prints."""
    command = [sys.executable, "-m", "swarmctl.cli", "gcs", *args, "--listen", "127.0.0.1:0"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=REPO
    )
    try:
        yield _url_of(proc, timeout_s)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        for stream in (proc.stdout, proc.stderr):
            stream.close()


def _url_of(proc: subprocess.Popen, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        while time.monotonic() < deadline:
            if sel.select(timeout=0.5):
                line = proc.stdout.readline()
                if line.startswith("map: "):
                    return line.split()[1]
                if not line:
                    break
    if proc.poll() is None:
        proc.kill()
    code = proc.wait(10)
    raise AssertionError(f"no map address (exit {code}): {proc.stderr.read()[-3000:]}")
