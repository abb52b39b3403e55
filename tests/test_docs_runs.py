"""docs/runs.md as a test: its examples run, in order, against a live server and its store file."""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib
from livesupport import running_server

matplotlib.use("Agg")

DOC = Path(__file__).resolve().parent.parent / "docs" / "runs.md"


def test_the_examples_of_docs_python_run(tmp_path):
    blocks = re.findall(r"```python\n(.+?)\n```", DOC.read_text(), flags=re.S)
    assert len(blocks) >= 4
    db = str(tmp_path / "experiments.db")
    with running_server(db, token="d0cs") as port:
        scope = dict(URL=f"http://127.0.0.1:{port}", TOKEN="d0cs", DB=db, TMP=str(tmp_path))
        for i, code in enumerate(blocks):
            exec(compile(code, f"docs/runs.md block {i + 1}", "exec"), scope)  # noqa: S102
    assert (tmp_path / "run.png").stat().st_size > 1000
