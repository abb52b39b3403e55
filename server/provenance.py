"""Provenance of a run: what software produced it, from which commit, on which host.

Stored with every run (QCoDeS's snapshot, bluesky's start document) so a result can be traced
and re-created: softpneu's version, the git commit of the checkout it ran from (with a dirty
flag: tracked files changed since the commit), the Python, numpy and numba versions, the host.
Installed from a wheel there is no checkout: ``git`` is then ``None``.
"""

from __future__ import annotations

import os
import platform
import shutil
import subprocess
from functools import lru_cache
from importlib import metadata
from typing import Any

import softpneu

__all__ = ["provenance", "git_state", "package_versions", "ROOT"]

#: The directory holding the ``softpneu`` package: a checkout (whose git state a run records), or site-packages.
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(softpneu.__file__)))
_GIT_TIMEOUT = 10.0


def _version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


@lru_cache(maxsize=1)
def package_versions() -> dict[str, str | None]:
    """Versions of softpneu, Python, numpy and numba (read once per process)."""
    import numba
    import numpy

    return dict(softpneu=_version("softpneu"), python=platform.python_version(), numpy=numpy.__version__,
                numba=numba.__version__)


def _git(root: str, *args: str) -> str | None:
    try:
        out = subprocess.run(["git", "-C", root, *args], capture_output=True, text=True, timeout=_GIT_TIMEOUT,
                             env={**os.environ, "GIT_OPTIONAL_LOCKS": "0"})
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def git_state(root: str = ROOT) -> dict[str, Any] | None:
    """``{"commit": sha, "dirty": bool}`` of the checkout at ``root``, or ``None`` if it is not one.

    Only ``root`` itself counts (a ``.git`` directory or worktree file in it): a wheel installed in
    a virtual environment that happens to sit inside some repository is not that repository's
    commit. ``dirty``: tracked files differ from the commit (untracked files, such as a run store,
    do not count).
    """
    if shutil.which("git") is None or not os.path.exists(os.path.join(root, ".git")):
        return None
    top = _git(root, "rev-parse", "--show-toplevel")
    if top is None or os.path.realpath(top) != os.path.realpath(root):
        return None
    commit = _git(root, "rev-parse", "HEAD")
    if not commit:
        return None
    status = _git(root, "status", "--porcelain", "--untracked-files=no")
    return dict(commit=commit, dirty=None if status is None else bool(status))


def provenance(root: str = ROOT, law: tuple[str, str] | None = None) -> dict[str, Any]:
    """Everything a run records about what produced it.

    ``law``: the run's ``(controller, plant)``; its source is recorded under ``law``
    (:func:`softpneu.laws.law_provenance`: the law file's path and sha256, the providing package
    and its version, or the softpneu module of a paper law).

    Returns
    -------
    dict
        ``softpneu, python, numpy, numba`` (versions), ``git`` (:func:`git_state`, or ``None``),
        ``host`` (the machine's name) and ``platform``.
    """
    out = dict(package_versions(), git=git_state(root), host=platform.node(), platform=platform.platform())
    if law is not None:
        from softpneu.laws import law_provenance

        out["law"] = law_provenance(*law)
    return out
