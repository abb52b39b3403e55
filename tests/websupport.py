"""Browser helpers for the panel's tests: Chromium (headless; /usr/bin/chromium or $CHROMIUM) through Playwright,
never a download."""

from __future__ import annotations

import contextlib
import io
import os
import time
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


def add_plan_row(page: sync_api.Page, timeout: float = 60.0) -> sync_api.Locator:
    """Click the plan editor's add-step button; the new row once it is drawn.

    A browser starved of CPU (CI's busy machine, with a hog on the other core) once lost the
    click: the editor's state never grew, and the row never came. The click is repeated while
    the state has not grown, never after, so a slow click cannot add two rows.
    """
    n = page.evaluate("window.softpneuPlan.rows.length")
    deadline = time.monotonic() + timeout
    while True:
        page.click("#plan-add")
        try:
            page.wait_for_function(f"window.softpneuPlan.rows.length > {n}", timeout=10_000)
            break
        except sync_api.TimeoutError:
            if time.monotonic() > deadline:
                raise
    row = page.locator(f'#plan-steps tbody tr[data-step="{n}"]')
    row.wait_for(timeout=timeout * 1000)
    return row


def stored_plan_runs(http: object, plan: dict, kps: tuple[float, ...] = (0.5, 1.0)) -> list[int]:
    """Run ``plan`` once per IDA-PBC gain ``kp`` as scripted sim sessions (virtual time, ``wait``); their run ids.

    ``http``: an httpx client on a live server (tests/conftest.py's ``live_server``)."""
    ids = []
    for kp in kps:
        r = http.post("/api/sessions", json={"controller": "idapbc", "gains": {"kp": kp}, "plan": plan,
                                             "realtime": False, "wait": True})
        assert r.status_code == 201, r.text
        ids.append(r.json()["id"])
    return ids


def pixels(png: bytes) -> np.ndarray:
    """An RGB screenshot as a float array (h, w, 3)."""
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)
