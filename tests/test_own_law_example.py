"""examples/04_own_law: the LQR law of a file against law (16) in an experiment on the twin."""

from __future__ import annotations

import sys
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "04_own_law"


def test_the_own_law_example_runs_and_its_law_settles(tmp_path):
    sys.path.insert(0, str(EXAMPLE))
    try:
        import run
    finally:
        sys.path.remove(str(EXAMPLE))
    out = run.run(db=str(tmp_path / "x.db"), plot=str(tmp_path / "p.png"), trials=1)
    assert out["status"] == "completed" and len(out["runs"]) == 2
    per = {g["controller"]: g for g in out["per_controller"]}
    assert per["lqi"]["metrics"]["theta_settling_time"]["mean"] < 6.0
    assert abs(per["lqi"]["metrics"]["theta_steady_state_error"]["mean"]) < 1e-3
    assert (tmp_path / "p.png").stat().st_size > 10_000
    assert "| lqi | 1 |" in run.table(out)
