"""docs/python.md: every public entry point appears in it, and its examples run."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOC = (ROOT / "docs" / "python.md").read_text()
EXAMPLES = re.findall(r"```python\n(.*?)```", DOC, flags=re.S)

#: The public entry points of the science and the lab (the HTTP face is docs/api.md's).
ENTRY_POINTS = {
    "softpneu.simulate": ["simulate", "plan_runner", "Stepper", "ClosedLoop"],
    "softpneu.batch": ["simulate_batch"],
    "softpneu.stability": ["check", "linearise"],
    "softpneu.linear": ["linearize", "linear_loop", "loop_at_command"],
    "softpneu.entry": ["law_and_model"],
    "softpneu.controllers": ["Controller"],
    "softpneu.params": ["preset", "Params"],
    "softpneu.plan": ["load_plan"],
    "softpneu.metrics": ["step_metrics"],
    "softpneu.identify": ["fit"],
    "softpneu.twin_sensitivity": ["sensitivity"],
    "softpneu.envs": ["ControllerPolicy", "make_vector"],
    "softpneu.server.config": ["LabConfig", "ServerConfig"],
    "softpneu.server.store": ["Store"],
    "softpneu.server.manager": ["SessionManager"],
    "softpneu.server.rigs": ["default_rig_kinds"],
    "softpneu.server.experiments": ["ExperimentIn", "build_experiment", "Experiments"],
    "softpneu.server.sweeps": ["run_sweep"],
    "softpneu.server.identify_run": ["identify_stored_run"],
    "softpneu.server.reproduce_rig": ["EmulatorRunner", "step_test"],
    "softpneu.server.run": ["Run"],
    "softpneu.client": ["Client"],
}


def test_every_public_entry_point_is_in_docs_python():
    missing = []
    for module, names in ENTRY_POINTS.items():
        mod = importlib.import_module(module)
        for name in names:
            assert hasattr(mod, name), f"{module}.{name} does not exist"
            if f"`{module}.{name}`" not in DOC:
                missing.append(f"{module}.{name}")
    assert not missing, f"entry points missing from docs/python.md: {missing}"


def test_docs_python_has_examples():
    assert len(EXAMPLES) >= 4


@pytest.mark.parametrize("code", EXAMPLES, ids=[f"example{i}" for i in range(len(EXAMPLES))])
def test_docs_python_examples_run(code):
    exec(compile(code, "docs/python.md", "exec"), {"__name__": "docs_python"})
