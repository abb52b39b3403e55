"""Browser helpers for the panel's tests: Chromium (headless; /usr/bin/chromium or $CHROMIUM) through Playwright,
never a download."""

from __future__ import annotations

import contextlib
import io
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from playwright import sync_api

#: Where the browser tests look for Chromium unless the environment variable ``CHROMIUM`` names another binary.
DEFAULT_CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def chromium_path() -> Path:
    """The Chromium binary to drive: ``$CHROMIUM`` if set, else /usr/bin/chromium.

    When it is not there the test FAILS (never skips) with a message naming what is missing and how
    to get it: the browser tests are part of the suite, and a browser is never downloaded.
    """
    given = os.environ.get("CHROMIUM")
    path = Path(given) if given else DEFAULT_CHROMIUM
    if path.is_file() and os.access(path, os.X_OK):
        return path
    if given:
        pytest.fail(f"CHROMIUM={given} is not an executable file: point CHROMIUM at a Chromium or Chrome binary "
                    "(the browser tests never download one)", pytrace=False)
    pytest.fail(f"Chromium is missing: no {DEFAULT_CHROMIUM}. Install it (Debian/Ubuntu: apt-get install chromium) "
                "or set CHROMIUM to a Chromium or Chrome binary (the browser tests never download one)",
                pytrace=False)


@contextlib.contextmanager
def chromium() -> Iterator[sync_api.Browser]:
    executable = chromium_path()
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(executable), args=ARGS)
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
    page.wait_for_function("window.softpneu && window.softpneu.ready === true", timeout=60_000)
    try:
        yield page
    finally:
        ctx.close()
    assert not errors, errors


def pixels(png: bytes) -> np.ndarray:
    """An RGB screenshot as a float array (h, w, 3)."""
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)
