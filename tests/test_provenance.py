"""Provenance of a run: versions, the git commit and dirty flag of the checkout, the host."""

from __future__ import annotations

import platform
import subprocess

import numba
import numpy

from softpneu.server.provenance import ROOT, git_state, provenance


def _git(cwd, *args):
    return subprocess.run(["git", "-C", str(cwd), *args], check=True, capture_output=True, text=True).stdout.strip()


def test_versions_and_host():
    p = provenance()
    assert p["softpneu"] == "0.1.0"
    assert p["python"] == platform.python_version()
    assert p["numpy"] == numpy.__version__ and p["numba"] == numba.__version__
    assert p["host"] == platform.node() and p["platform"]


def test_the_checkout_s_commit():
    state = provenance()["git"]
    assert state is not None, f"{ROOT} is a checkout"
    assert state["commit"] == _git(ROOT, "rev-parse", "HEAD")
    assert isinstance(state["dirty"], bool)


def test_dirty_flag_follows_tracked_files_only(tmp_path):
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    (repo / "a.py").write_text("x = 1\n")
    _git(repo, "add", "a.py")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@example.org", "commit", "-qm", "one")
    sha = _git(repo, "rev-parse", "HEAD")
    assert git_state(str(repo)) == {"commit": sha, "dirty": False}
    (repo / "experiments.db").write_text("untracked")  # a run store next to the code is not a change
    assert git_state(str(repo)) == {"commit": sha, "dirty": False}
    (repo / "a.py").write_text("x = 2\n")
    assert git_state(str(repo)) == {"commit": sha, "dirty": True}


def test_no_checkout_gives_none_even_inside_another_repository(tmp_path):
    # a wheel's install directory: no .git of its own, though it may sit in someone's repository
    repo = tmp_path / "repo"
    site = repo / "venv" / "site-packages"
    site.mkdir(parents=True)
    _git(repo, "init", "-q")
    assert git_state(str(site)) is None
    assert git_state(str(tmp_path / "nowhere")) is None
    assert provenance(str(site))["git"] is None
