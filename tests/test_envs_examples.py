"""examples/03_learning on a short budget: each learns, prints its before/after cost, and lowers it."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent.parent / "examples" / "03_learning"


def costs(out: str, word: str) -> tuple[float, float]:
    before = re.search(rf"^before .*?{word} ([0-9.]+)", out, re.M)
    after = re.search(rf"^after .*?{word} ([0-9.]+)", out, re.M)
    assert before and after, out
    return float(before.group(1)), float(after.group(1))


@pytest.mark.parametrize("script, word", [("01_tune_gains.py", "cost"), ("02_residual_ars.py", "tracking cost")])
def test_learning_example_lowers_its_cost(script, word):
    out = subprocess.run([sys.executable, str(HERE / script), "--quick"], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr
    before, after = costs(out.stdout, word)
    assert 0 < after < before  # seeded: the short budget already improves on the start
    assert "lowered by" in out.stdout
