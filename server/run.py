"""A stored run as a Python object: the same from the store file and from a server.

``Store.open_direct(path).run(id)`` (:meth:`softpneu.server.store.Store.run`) and
``softpneu.client.Client(url).run(id)`` both give a :class:`Run`: its ``row`` (the ``runs`` row, JSON
columns decoded, as ``GET /api/runs/{id}`` gives it), ``events``, ``metrics``, and the samples on
demand: :meth:`Run.arrays` (a dict of float64 numpy arrays, bit for bit as stored), :meth:`Run.frame`
(a pandas DataFrame; pandas is optional: ``pip install softpneu[pandas]``) and :meth:`Run.plot`
(matplotlib). Where the samples come from is the ``source``: the store's blocks, or the server's
``GET /api/runs/{id}/samples?format=npz``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Run", "SampleSource"]

#: ``source(channels, every) -> {channel: array}``: a run's samples (``channels`` None: all of them).
SampleSource = Callable[[Sequence[str] | None, int], dict[str, np.ndarray]]


@dataclass
class Run:
    """One stored run: its row, events and metrics, its samples when asked for."""

    row: dict[str, Any]
    events: list[dict[str, Any]]
    source: SampleSource = field(repr=False, compare=False)

    @property
    def id(self) -> int:
        return int(self.row["id"])

    @property
    def status(self) -> str:
        return str(self.row.get("status"))

    @property
    def channels(self) -> list[str]:
        return list(self.row.get("channels") or [])

    @property
    def metrics(self) -> dict[str, Any]:
        return dict(self.row.get("metrics") or {})

    def arrays(self, channels: Sequence[str] | None = None, every: int = 1) -> dict[str, np.ndarray]:
        """The samples as ``{channel: float64 array}`` (every ``every``-th; ``t`` always included)."""
        want = None
        if channels is not None:
            want = list(dict.fromkeys(["t", *channels]))
            missing = [c for c in want if c not in self.channels]
            if missing:
                raise KeyError(f"run {self.id} has no channel {missing[0]!r} (channels: {', '.join(self.channels)})")
        return self.source(want, int(every))

    def frame(self, channels: Sequence[str] | None = None, every: int = 1) -> Any:
        """The samples as a pandas DataFrame, one column per channel (needs pandas)."""
        try:
            import pandas as pd
        except ImportError:
            raise ImportError("Run.frame() needs pandas: pip install 'softpneu[pandas]'") from None
        return pd.DataFrame(self.arrays(channels, every))

    def plot(self, channels: Sequence[str] = ("theta", "theta_ref"), ax: Any = None, every: int = 1) -> Any:
        """Channels against ``t`` on a matplotlib axes (a new figure's when ``ax`` is None); the axes."""
        import matplotlib.pyplot as plt

        data = self.arrays([c for c in channels if c != "t"], every)
        if ax is None:
            _, ax = plt.subplots(figsize=(7, 3.5), constrained_layout=True)
        for c in channels:
            if c != "t":
                ax.plot(data["t"], data[c], label=c)
        ax.set_xlabel("t (s)")
        ax.set_title(f"run {self.id}: {self.row.get('controller')} ({self.status})")
        ax.legend(loc="best")
        return ax
