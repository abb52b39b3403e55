"""A small gain sweep through the experiment server's API, then the comparison of the runs.

Start the server first (``softpneu serve``, or ``python -c "from softpneu.server.api.main import serve; serve()"``),
then ``python examples/02_server/01_gain_sweep.py [--url http://127.0.0.1:8000] [--token TOKEN]``.

It talks to the server through :class:`softpneu.client.Client`: each run comes back as a ``Run``
(its row, metrics and samples as numpy arrays, bit for bit as stored).
"""

from __future__ import annotations

import argparse

from softpneu.client import Client, ClientError


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="http://127.0.0.1:8000")
    ap.add_argument("--token", default=None, help="the server's token, if it has one")
    ap.add_argument("--controller", default="idapbc")
    ap.add_argument("--gain", default="kp")
    ap.add_argument("--values", default="0.25,0.5,1.0")
    args = ap.parse_args()
    with Client(args.url, token=args.token) as api:
        runs = []
        for v in (float(x) for x in args.values.split(",")):
            try:
                run = api.run_session({
                    "controller": args.controller, "gains": {args.gain: v}, "setpoint": {"theta": 0.5},
                    "preset": "paper-sim-clipped", "disturbances": {"f0": 2.0}, "duration": 10.0,
                    "realtime": False, "tags": ["gain-sweep"]})
            except ClientError as exc:
                raise SystemExit(f"{exc.status}: {exc.detail}") from None
            runs.append(run)
            theta = run.arrays(["theta"])["theta"]
            print(f"run {run.id}: {args.gain}={v:g} -> {run.status}")
            print(f"  {theta.size} samples, final theta {theta[-1]:.4f} rad")
        ids = [r.id for r in runs]
        cmp = api.http.get("/api/compare", params={"runs": ",".join(map(str, ids))}).json()
    print("\ndiffering settings:", ", ".join(cmp["differ"]))
    names = list(cmp["metrics"])
    print(f"\n{'metric':28s}" + "".join(f"{'run ' + str(i):>14s}" for i in ids))
    for m in names:
        cells = []
        for i in ids:
            v = cmp["metrics"][m].get(str(i))
            cells.append(f"{v:>14.4g}" if isinstance(v, (int, float)) else f"{str(v):>14s}")
        print(f"{m:28s}" + "".join(cells))


if __name__ == "__main__":
    main()
