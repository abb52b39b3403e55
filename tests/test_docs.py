"""Docs as tests: the README's set-up commands, CI and the CLI reference stay in step."""

import re
from pathlib import Path

from cli import build_parser

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()


def _setup_commands() -> list[str]:
    section = README.split("## Set up", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```sh\n(.+?)\n```", section, flags=re.S)


def test_readme_has_exactly_two_setup_commands():
    cmds = _setup_commands()
    assert len(cmds) == 2
    assert all("\n" not in c for c in cmds)
    assert cmds[1].endswith("pytest")


def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text()
    assert _setup_commands()[1] in ci.splitlines()


def test_every_cli_command_and_flag_is_documented():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name, p in sub.choices.items():
        assert f"softpneu {name}" in README, name
        for action in p._actions:
            for opt in action.option_strings:
                if opt in ("-h", "--help"):
                    continue
                assert opt in README, f"{name} {opt} is not in the README"


def test_every_paper_reading_note_is_in_docs_model():
    text = (ROOT / "docs" / "model.md").read_text()
    for note in range(1, 14):
        if note == 13:
            continue  # the stability matrix: docs/stability.md
        assert f"note {note}" in text or f"notes {note}" in text or f", {note})" in text, note
