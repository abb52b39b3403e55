"""Browser helpers for the panel's tests: Debian's Chromium (headless) through Playwright, never a download."""

from __future__ import annotations

import contextlib
import io
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from PIL import Image
from playwright import sync_api

CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@contextlib.contextmanager
def chromium() -> Iterator[sync_api.Browser]:
    assert CHROMIUM.exists(), "Debian's Chromium is missing: apt-get install -y chromium (.ci/run does)"
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        try:
            yield browser
        finally:
            browser.close()


@contextlib.contextmanager
def panel(browser: sync_api.Browser, url: str, width: int = 1280, height: int = 900) -> Iterator[sync_api.Page]:
    """The panel at ``url``, ready (``window.softpneu.ready``); fails on any page error."""
    ctx = browser.new_context(viewport={"width": width, "height": height})
    page = ctx.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    page.wait_for_function("window.softpneu && window.softpneu.ready === true", timeout=15_000)
    try:
        yield page
    finally:
        ctx.close()
    assert not errors, errors


def pixels(png: bytes) -> np.ndarray:
    """An RGB screenshot as a float array (h, w, 3)."""
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)
