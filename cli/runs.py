"""``softpneu runs``: the run store from the command line, on the SQLite file itself (no server).

Subcommands (each takes ``--db PATH``, default ``experiments.db``)::

    softpneu runs list [--controller NAME] [--status S] [--tag T] [--limit N] [--json]
    softpneu runs show ID [--json]
    softpneu runs export ID [ID...] [--format csv|json|npz|parquet|mcap] [--out FILE|DIR] [--channels a,b] [--every N]
    softpneu runs compare ID ID ... [--json]
    softpneu runs delete ID [--force]
    softpneu runs tag ID TAG ... [--remove]
    softpneu runs note ID TEXT [--append]

:func:`add_runs_parser` registers them on an argparse subparsers object; each handler is
``func(args) -> int``. Bad input raises :class:`softpneu.server.errors.FieldError` (a ``ValueError``)
whose one-line message starts with the flag or argument it is about (``--status: ...``,
``ID: no run 42 in experiments.db``); the command line prints it and exits with 2.

The store is opened with :meth:`softpneu.server.store.Store.open_direct`: no writer thread, and runs
left ``running`` stay as they are (a server may be running on the same file; WAL lets both
work). ``delete`` refuses a run whose status is ``running`` unless ``--force``.

The helpers :func:`settings_of`, :func:`differing`, :func:`metrics_side_by_side` and
:func:`samples_csv` are shared with the REST API (``GET /api/compare``, ``.../samples``).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from softpneu.server.contracts import RUN_STATUSES

from .errors import CliError

if TYPE_CHECKING:  # the store (numpy, sqlite-utils) is imported when a command runs, not to build the parser

    from softpneu.server.store import Store

__all__ = ["add_runs_parser", "open_store",
           "cmd_list", "cmd_show", "cmd_export", "cmd_compare", "cmd_delete", "cmd_tag", "cmd_note"]

MAX_TAGS = 50
TAG_MAX_LEN = 64


# -- argument checks --------------------------------------------------------------------------------
def open_store(path: str) -> Store:
    from softpneu.server.store import Store, StoreError

    try:
        return Store.open_direct(path)
    except StoreError as exc:
        raise CliError("--db", str(exc)) from None


def _run_id(text: Any, loc: str = "ID") -> int:
    s = str(text).strip()
    if not re.fullmatch(r"[0-9]{1,18}", s) or int(s) < 1:
        raise CliError(loc, f"{text!r} is not a run id (a positive integer)")
    return int(s)


def _get_run(store: Store, rid: int, loc: str = "ID") -> dict[str, Any]:
    run = store.get_run(rid)
    if run is None:
        raise CliError(loc, f"no run {rid} in {store.path}")
    return run


def _positive(value: int | None, flag: str, top: int = 10**12) -> None:
    if value is not None and not 1 <= value <= top:
        raise CliError(flag, f"must be between 1 and {top}, got {value}")


def _tags(items: Sequence[str]) -> list[str]:
    out = []
    for t in items:
        t = t.strip()
        if not t:
            raise CliError("TAG", "a tag must not be empty")
        if len(t) > TAG_MAX_LEN:
            raise CliError("TAG", f"a tag has at most {TAG_MAX_LEN} characters, got {len(t)}")
        out.append(t)
    return out


# -- output -----------------------------------------------------------------------------------------
def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:.6g}" if math.isfinite(v) else str(v)
    if isinstance(v, (dict, list)):
        from softpneu.server.store import jsonsafe  # the store (sqlite_utils, pandas) only when a command needs it

        return json.dumps(jsonsafe(v), separators=(",", ":"))
    return str(v)


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]], out: Any) -> None:
    cells = [[_fmt(c) if not isinstance(c, str) else c for c in row] for row in rows]
    widths = [max([len(h)] + [len(r[i]) for r in cells]) for i, h in enumerate(header)]
    out.write("  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True)).rstrip() + "\n")
    for r in cells:
        out.write("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() + "\n")


def _print_json(obj: Any) -> None:
    from softpneu.server.store import jsonsafe

    sys.stdout.write(json.dumps(jsonsafe(obj), indent=2, allow_nan=False) + "\n")


def _short(text: str | None, n: int = 40) -> str:
    text = " ".join((text or "").split())
    return text if len(text) <= n else text[: n - 1] + "…"


# -- handlers ----------------------------------------------------------------------------------------
def cmd_list(args: argparse.Namespace) -> int:
    """Runs, newest first, with filters."""
    if args.status is not None and args.status not in RUN_STATUSES:
        raise CliError("--status", f"unknown status {args.status!r} (known: {', '.join(RUN_STATUSES)})")
    _positive(args.limit, "--limit", 100_000)
    store = open_store(args.db)
    total, runs = store.list_runs(controller=args.controller, status=args.status, tag=args.tag, limit=args.limit)
    if args.json:
        _print_json(dict(total=total, runs=runs))
        return 0
    rows = [[r["id"], (r.get("created") or "")[:19].replace("T", " "), r.get("controller"), r.get("plant"),
             r.get("status"), r.get("duration"), r.get("samples"),
             ",".join(r.get("tags") or []), _short(r.get("notes"))] for r in runs]
    _table(["id", "created (UTC)", "controller", "plant", "status", "duration", "samples", "tags", "notes"], rows,
           sys.stdout)
    shown = len(runs)
    sys.stdout.write(f"{shown} of {total} run(s)" + (f" (--limit {args.limit})" if shown < total else "") + "\n")
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    """One run: its settings, status, metrics and events."""
    rid = _run_id(args.id)
    store = open_store(args.db)
    run = _get_run(store, rid)
    run["events"] = store.events(rid)
    if args.json:
        _print_json(run)
        return 0
    out = sys.stdout
    sp = run.get("setpoint") or {}
    out.write(f"run {rid}: {run.get('controller')} on the {run.get('plant')} plant, rig {run.get('rig')}: "
              f"{run.get('status')}" + (f" ({run['error']})" if run.get("error") else "") + "\n")
    fields = [("setpoint", f"theta={_fmt(sp.get('theta'))} gamma={_fmt(sp.get('gamma'))}"),
              ("gains", " ".join(f"{k}={_fmt(v)}" for k, v in (run.get("gains") or {}).items()) or "-"),
              ("preset", run.get("preset")), ("scenario", run.get("scenario")),
              ("rate", f"{_fmt(run.get('rate'))} Hz"), ("duration", f"{_fmt(run.get('duration'))} s"),
              ("realtime", run.get("realtime")), ("samples", run.get("samples")),
              ("ticks", f"{run.get('ticks')} (skipped {run.get('skipped')}, overruns {run.get('overruns')})"),
              ("created", run.get("created")), ("started", run.get("started")), ("ended", run.get("ended")),
              ("tags", ", ".join(run.get("tags") or []) or "-"), ("notes", run.get("notes") or "-"),
              ("channels", ", ".join(run.get("channels") or []))]
    for k, v in fields:
        out.write(f"  {k:10s} {_fmt(v) if not isinstance(v, str) else v}\n")
    metrics = run.get("metrics") or {}
    out.write("metrics\n" if metrics else "metrics    -\n")
    for k, v in metrics.items():
        out.write(f"  {k:28s} {_fmt(v)}\n")
    out.write("events\n")
    for e in run["events"]:
        t = "-" if e.get("t") is None else f"{e['t']:.3f} s"
        out.write(f"  {t:>10s}  {e['kind']:9s} {_fmt(e.get('data')) if e.get('data') is not None else ''}".rstrip()
                  + "\n")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    """Runs' samples as CSV (the core's format), JSON, NumPy .npz, Parquet or MCAP, to a file, a folder or stdout.

    One run as csv or json goes to ``--out FILE`` (or stdout) as before. Several runs, npz, parquet and mcap,
    or an ``--out`` that is a folder: each run to ``DIR/run-ID.<format>``; beside a CSV, its row and
    events as ``run-ID.meta.json`` (npz, parquet and mcap carry them inside).
    """
    ids = list(dict.fromkeys(_run_id(x) for x in args.ids))
    fmt = args.format
    if fmt is None:
        fmt = "json" if args.out and args.out.lower().endswith(".json") else "csv"
    if fmt not in EXPORT_FORMATS:
        raise CliError("--format", f"must be one of {', '.join(EXPORT_FORMATS)}, got {fmt!r}")
    _positive(args.every, "--every")
    import os

    folder = len(ids) > 1 or fmt in ("npz", "parquet", "mcap") or bool(args.out and os.path.isdir(args.out))
    if folder and (not args.out or args.out == "-"):
        raise CliError("--out", f"give the folder to write run-ID.{fmt} into (--out DIR)")
    if fmt in ("parquet", "mcap"):
        from softpneu.server.exports import ExportError, mcap_module, parquet_module

        try:
            parquet_module() if fmt == "parquet" else mcap_module()
        except ExportError as exc:
            raise CliError("--format", str(exc)) from None
    store = open_store(args.db)
    runs = [_get_run(store, rid) for rid in ids]
    chans_of = {run["id"]: _export_channels(run, args.channels) for run in runs}
    if not folder:
        return _export_one(store, runs[0], chans_of[runs[0]["id"]], fmt, args)
    try:
        os.makedirs(args.out, exist_ok=True)
    except OSError as exc:
        raise CliError("--out", f"cannot make the folder {args.out}: {exc.strerror or exc}") from None
    from softpneu.server.exports import export_bytes

    for run in runs:
        rid, chans = run["id"], chans_of[run["id"]]
        obj = store.run(rid)
        assert obj is not None
        if fmt == "json":
            files = {f"run-{rid}.json": _export_text(store, run, chans, fmt, args).encode()}
        else:
            files = {f"run-{rid}.{fmt}": export_bytes(obj, fmt, chans, args.every or 1)}
            if fmt == "csv":
                files[f"run-{rid}.meta.json"] = json.dumps(dict(run=obj.row, events=obj.events), indent=2,
                                                           allow_nan=False).encode()
        for name, data in files.items():
            path = os.path.join(args.out, name)
            try:
                with open(path, "wb") as fh:
                    fh.write(data)
            except OSError as exc:
                raise CliError("--out", f"cannot write {path}: {exc.strerror or exc}") from None
        sys.stderr.write(f"run {rid}: {run.get('samples')} samples x {len(chans)} channels -> "
                         f"{os.path.join(args.out, f'run-{rid}.{fmt}')}\n")
    return 0


EXPORT_FORMATS = ("csv", "json", "npz", "parquet", "mcap")


def _export_channels(run: dict[str, Any], text: str | None) -> list[str]:
    from softpneu.server.exports import export_channels

    try:
        return export_channels(run, text)
    except ValueError as exc:
        raise CliError("--channels", str(exc)) from None


def _export_text(store: Store, run: dict[str, Any], chans: list[str], fmt: str, args: argparse.Namespace) -> str:
    import numpy as np

    from softpneu.server.compare import samples_csv
    from softpneu.server.store import float_list, jsonsafe

    rid = run["id"]
    data = store.samples(rid, chans, args.every or 1) if chans else np.zeros((0, 0))
    if fmt == "csv":
        return samples_csv(data, chans)
    return json.dumps(dict(run=rid, channels=chans, every=args.every or 1, count=int(data.shape[0]),
                           status=run.get("status"), metrics=jsonsafe(run.get("metrics")),
                           samples=float_list(data)), allow_nan=False) + "\n"


def _export_one(store: Store, run: dict[str, Any], chans: list[str], fmt: str, args: argparse.Namespace) -> int:
    """One run as csv or json to ``--out FILE`` or stdout (the command's first form)."""
    text = _export_text(store, run, chans, fmt, args)
    if not args.out or args.out == "-":
        sys.stdout.write(text)
        return 0
    try:
        with open(args.out, "w", newline="") as fh:
            fh.write(text)
    except OSError as exc:
        raise CliError("--out", f"cannot write {args.out}: {exc.strerror or exc}") from None
    rows = text.count("\n") - 1 if fmt == "csv" else json.loads(text)["count"]
    sys.stderr.write(f"run {run['id']}: {rows} samples x {len(chans)} channels -> {args.out}\n")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    """Metrics side by side and the settings (gains, parameters, ...) that differ."""
    ids = list(dict.fromkeys(_run_id(x) for x in args.ids))
    if len(ids) < 2:
        raise CliError("ID", "give at least two different run ids to compare")
    from softpneu.server.compare import differing, metrics_side_by_side

    store = open_store(args.db)
    runs = [_get_run(store, rid) for rid in ids]
    metrics, differ = metrics_side_by_side(runs), differing(runs)
    if args.json:
        _print_json(dict(runs=[dict(id=r["id"], controller=r.get("controller"), plant=r.get("plant"),
                                    status=r.get("status"), gains=r.get("gains"), setpoint=r.get("setpoint"),
                                    tags=r.get("tags")) for r in runs], metrics=metrics, differ=differ))
        return 0
    out = sys.stdout
    header = ["", *[f"run {i}" for i in ids]]
    out.write("settings that differ\n" if differ else "settings that differ: none\n")
    if differ:
        _table(header, [[k, *[v.get(str(i)) for i in ids]] for k, v in differ.items()], out)
    out.write("\nmetrics\n" if metrics else "\nmetrics: none stored\n")
    if metrics:
        _table(header, [[k, *[v.get(str(i)) for i in ids]] for k, v in metrics.items()]
               + [["status", *[r.get("status") for r in runs]]], out)
    return 0


def cmd_delete(args: argparse.Namespace) -> int:
    """Delete a run with its samples and events."""
    rid = _run_id(args.id)
    store = open_store(args.db)
    run = _get_run(store, rid)
    if run.get("status") == "running" and not args.force:
        raise CliError("ID", f"run {rid} is running (a server may be writing it); stop its session first, "
                                  "or --force")
    store.delete_run(rid)
    sys.stdout.write(f"deleted run {rid} ({run.get('samples')} samples)\n")
    return 0


def cmd_tag(args: argparse.Namespace) -> int:
    """Add tags to a run (or remove them with --remove)."""
    rid = _run_id(args.id)
    tags = _tags(args.tags)
    store = open_store(args.db)
    run = _get_run(store, rid)
    have = list(run.get("tags") or [])
    new = [t for t in have if t not in tags] if args.remove else list(dict.fromkeys(have + tags))
    if len(new) > MAX_TAGS:
        raise CliError("TAG", f"a run has at most {MAX_TAGS} tags, this would make {len(new)}")
    store.set_tags_notes(rid, tags=new)
    sys.stdout.write(f"run {rid}: tags {', '.join(new) or '(none)'}\n")
    return 0


def cmd_note(args: argparse.Namespace) -> int:
    """Set (or --append to) a run's notes."""
    rid = _run_id(args.id)
    store = open_store(args.db)
    run = _get_run(store, rid)
    text = args.text
    if args.append and run.get("notes"):
        text = run["notes"].rstrip("\n") + "\n" + text
    if len(text) > 20_000:
        raise CliError("TEXT", f"notes have at most 20000 characters, got {len(text)}")
    store.set_tags_notes(rid, notes=text)
    sys.stdout.write(f"run {rid}: notes set ({len(text)} characters)\n")
    return 0


# -- argparse ------------------------------------------------------------------------------------------
def add_runs_parser(subparsers: Any) -> None:
    """Register ``list, show, export, compare, delete, tag, note`` on an argparse subparsers object.

    Each subcommand sets ``func`` (``func(args) -> int``) and takes ``--db PATH``.
    """

    def sub(name: str, help: str, func: Any) -> argparse.ArgumentParser:
        p = subparsers.add_parser(name, help=help, description=help)
        p.add_argument("--db", default="experiments.db", metavar="PATH", help="SQLite file of the run store")
        p.set_defaults(func=func)
        return p

    p = sub("list", "list stored runs, newest first", cmd_list)
    p.add_argument("--controller", metavar="NAME", help="only runs of this controller")
    p.add_argument("--status", metavar="STATUS", help="only runs with this status: " + ", ".join(RUN_STATUSES))
    p.add_argument("--tag", metavar="TAG", help="only runs with this tag")
    p.add_argument("--limit", type=int, default=50, metavar="N", help="at most N runs (50)")
    p.add_argument("--json", action="store_true", help="print JSON")

    p = sub("show", "one run: settings, status, metrics and events", cmd_show)
    p.add_argument("id", metavar="ID")
    p.add_argument("--json", action="store_true", help="print JSON")

    p = sub("export", "runs' samples as CSV, JSON, NumPy .npz, Parquet or MCAP", cmd_export)
    p.add_argument("ids", nargs="+", metavar="ID")
    p.add_argument("--format", default=None, metavar="csv|json|npz|parquet|mcap",
                   help="csv (the format of softpneu simulate --out), json, npz or parquet (float64 bit for bit, "
                        "with the run's row and events; parquet needs softpneu[parquet]), mcap (for Foxglove; "
                        "softpneu[mcap]); default from --out, else csv")
    p.add_argument("--out", metavar="FILE|DIR", help="file to write (one run, csv or json; default: stdout), or "
                                                     "the folder for run-ID.<format> files")
    p.add_argument("--channels", metavar="a,b", help="comma-separated channels (t is always included)")
    p.add_argument("--every", type=int, default=None, metavar="N", help="keep every N-th sample")

    p = sub("compare", "metrics side by side and the settings that differ", cmd_compare)
    p.add_argument("ids", nargs="+", metavar="ID")
    p.add_argument("--json", action="store_true", help="print JSON")

    p = sub("delete", "delete a run with its samples and events", cmd_delete)
    p.add_argument("id", metavar="ID")
    p.add_argument("--force", action="store_true", help="also a run whose status is running")

    p = sub("tag", "add tags to a run", cmd_tag)
    p.add_argument("id", metavar="ID")
    p.add_argument("tags", nargs="+", metavar="TAG")
    p.add_argument("--remove", action="store_true", help="remove these tags instead")

    p = sub("note", "set a run's notes", cmd_note)
    p.add_argument("id", metavar="ID")
    p.add_argument("text", metavar="TEXT")
    p.add_argument("--append", action="store_true", help="append a line to the notes instead")
