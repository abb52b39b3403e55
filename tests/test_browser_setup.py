"""The browser tests find Chromium at /usr/bin/chromium or $CHROMIUM, and fail (never skip) saying what is missing."""

from __future__ import annotations

import pytest
import websupport
from websupport import chromium_path


def test_chromium_named_by_the_environment_is_used(monkeypatch, tmp_path):
    fake = tmp_path / "chrome"
    fake.write_text("#!/bin/sh\n")
    fake.chmod(0o755)
    monkeypatch.setenv("CHROMIUM", str(fake))
    assert chromium_path() == fake


def test_a_missing_chromium_fails_naming_the_variable(monkeypatch, tmp_path):
    monkeypatch.setenv("CHROMIUM", str(tmp_path / "nope"))
    with pytest.raises(pytest.fail.Exception, match=r"CHROMIUM=.*nope is not an executable file"):
        chromium_path()


def test_a_missing_default_fails_saying_how_to_get_it(monkeypatch, tmp_path):
    monkeypatch.delenv("CHROMIUM", raising=False)
    monkeypatch.setattr(websupport, "DEFAULT_CHROMIUM", tmp_path / "chromium")
    with pytest.raises(pytest.fail.Exception) as e:
        chromium_path()
    assert f"no {tmp_path / 'chromium'}" in str(e.value)
    assert "apt-get install chromium" in str(e.value) and "set CHROMIUM" in str(e.value)
