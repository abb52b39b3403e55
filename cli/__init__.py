"""The ``softpneu`` command line, one module per command group.

``simulate | reproduce | check`` (cli/science.py), ``serve`` (cli/serve.py), ``runs`` (cli/runs.py),
``sweep | identify`` (cli/sweep.py), ``rig check | clear`` (cli/rig.py), ``experiment``
(cli/experiment.py). Bad input exits with
code 2 and one line naming the flag (:class:`softpneu.cli.errors.CliError`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from softpneu.server.errors import FieldError

from .args import load_laws
from .errors import CliError, Parser
from .experiment import add_experiment_parser
from .rig import add_rig_parser
from .runs import add_runs_parser
from .science import add_science_parsers
from .serve import add_serve_parser
from .sweep import add_identify_parser, add_sweep_parser

__all__ = ["main", "build_parser", "CliError"]


def build_parser() -> argparse.ArgumentParser:
    ap = Parser(prog="softpneu", description="Soft continuum pneumatic manipulators: simulate, control, compare.")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=Parser)
    add_science_parsers(sub)
    add_serve_parser(sub)
    add_sweep_parser(sub)  # softpneu sweep
    add_identify_parser(sub)  # softpneu identify RUN
    add_rig_parser(sub)  # softpneu rig check|clear
    add_experiment_parser(sub)  # softpneu experiment PLAN
    rs = sub.add_parser("runs", help="list, show, export, compare, delete, tag and annotate stored runs")
    add_runs_parser(rs.add_subparsers(dest="runs_command", required=True, metavar="SUBCOMMAND", parser_class=Parser))
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    where = f"softpneu {args.command} {getattr(args, 'runs_command', '')}".rstrip()
    try:
        if hasattr(args, "law_file"):
            load_laws(args)
        return int(args.func(args))
    except CliError as e:
        print(f"{where}: error: {e}", file=sys.stderr)
        return 2
    except FieldError as e:  # a server-side check the command relies on (the store, a stored preset)
        print(f"{where}: error: {e.msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
