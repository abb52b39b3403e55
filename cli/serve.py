"""``softpneu serve``: the experiment server (REST API, live stream, run store, panel)."""

from __future__ import annotations

import argparse
import os
from typing import Any

from .args import add_law_file
from .errors import CliError

__all__ = ["add_serve_parser", "cmd_serve"]


def cmd_serve(args: argparse.Namespace) -> int:
    from softpneu.server.api.main import InsecureBindError, serve

    if not 0 < args.port < 65536:
        raise CliError("--port", f"must be between 1 and 65535, got {args.port}")
    if args.rt_priority is not None and not 0 <= args.rt_priority <= 99:
        raise CliError("--rt-priority", f"must be between 0 and 99, got {args.rt_priority}")
    if args.max_realtime is not None and args.max_realtime < 1:
        raise CliError("--max-realtime", f"must be at least 1, got {args.max_realtime}")
    rig_config = None
    if args.rig_config is not None:
        from softpneu.hardware.rigconfig import RigConfigError
        from softpneu.hardware.rigconfig import load as load_rig_config

        try:
            load_rig_config(args.rig_config)  # refuse a bad file now, not at the first session
        except RigConfigError as e:
            raise CliError("--rig-config", f"{e.field}: {e.message}" if e.field != "config" else e.message) from None
        rig_config = os.path.abspath(args.rig_config)
    from softpneu import laws

    if args.law_file:  # the server's processes (loop processes, workers) load the same files
        files = laws.env_paths() + [os.path.abspath(f) for f in args.law_file]
        os.environ[laws.ENV_VAR] = ":".join(dict.fromkeys(files))
    try:
        serve(args.host, args.port, args.db, log_level=args.log_level, loop=args.loop, rt_priority=args.rt_priority,
              rig_config=rig_config, max_realtime=args.max_realtime,
              allowed_hosts=tuple(args.allowed_host) if args.allowed_host else None)
    except InsecureBindError as e:
        raise CliError("--host", str(e)) from None
    except laws.LawError as e:  # a law of SOFTPNEU_LAW_FILES or of an installed package: the server does not start
        raise CliError(laws.ENV_VAR if not args.law_file else "--law-file", str(e)) from None
    except ValueError as e:  # a setting from the environment (SOFTPNEU_*) that does not parse
        raise CliError("serve", str(e)) from None
    return 0


def add_serve_parser(sub: Any) -> None:
    """``serve``: the experiment server."""
    v = sub.add_parser("serve", help="the experiment server: REST API, live stream, run store")
    add_law_file(v)
    v.add_argument("--host", default="127.0.0.1", help="address to bind (loopback unless SOFTPNEU_TOKEN is set)")
    v.add_argument("--port", type=int, default=8000)
    v.add_argument("--db", default="experiments.db", metavar="PATH", help="SQLite file of the run store")
    v.add_argument("--log-level", default="info", choices=("critical", "error", "warning", "info", "debug"))
    v.add_argument("--loop", choices=("thread", "process"), default=None,
                   help="where real-time control loops run (default thread; SOFTPNEU_LOOP)")
    v.add_argument("--rt-priority", type=int, default=None, metavar="N",
                   help="SCHED_FIFO priority 1..99 for real-time loops, best effort (SOFTPNEU_RT_PRIORITY)")
    v.add_argument("--rig-config", default=None, metavar="FILE",
                   help="TOML of the real rig for sessions with rig=serial (SOFTPNEU_RIG_CONFIG)")
    v.add_argument("--max-realtime", type=int, default=None, metavar="N",
                   help="most real-time sessions at once (default: the number of cores; SOFTPNEU_MAX_REALTIME)")
    v.add_argument("--allowed-host", action="append", metavar="NAME",
                   help="a further host name the server answers to (repeatable; SOFTPNEU_ALLOWED_HOSTS)")
    v.set_defaults(func=cmd_serve)
