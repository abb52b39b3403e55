"""A small gain sweep through the experiment server's API, then the comparison of the runs.

Start the server first (``softpneu serve``, or ``python -c "from softpneu.server.api.main import serve; serve()"``),
then ``python examples/02_server/01_gain_sweep.py [--url http://127.0.0.1:8000] [--token TOKEN]``.
"""

from __future__ import annotations

import argparse

import httpx


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="http://127.0.0.1:8000")
    ap.add_argument("--token", default=None, help="the server's token, if it has one")
    ap.add_argument("--controller", default="idapbc")
    ap.add_argument("--gain", default="kp")
    ap.add_argument("--values", default="0.25,0.5,1.0")
    args = ap.parse_args()
    headers = {"Authorization": f"Bearer {args.token}"} if args.token else {}
    with httpx.Client(base_url=args.url, headers=headers, timeout=120) as api:
        ids = []
        for v in (float(x) for x in args.values.split(",")):
            r = api.post("/api/sessions", json={
                "controller": args.controller, "gains": {args.gain: v}, "setpoint": {"theta": 0.5},
                "preset": "paper-sim-clipped", "disturbances": {"f0": 2.0}, "duration": 10.0,
                "realtime": False, "wait": True, "tags": ["gain-sweep"]})
            if r.status_code != 201:
                raise SystemExit(f"{r.status_code}: {r.json()['detail']}")
            run = r.json()
            ids.append(run["id"])
            print(f"run {run['id']}: {args.gain}={v:g} -> {run['status']}")
        cmp = api.get("/api/compare", params={"runs": ",".join(map(str, ids))}).json()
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
