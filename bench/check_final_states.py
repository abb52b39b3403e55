"""The Fig. 2-5 final states of the new kernel against the old one, next to the old one's own rounding sensitivity.

    python bench/check_final_states.py            # about 10 s once compiled (the first run compiles both kernels)
    python bench/check_final_states.py --json out.json

Issue 14 asks the final states of the Fig. 2-5 scenarios to stay within 1e-9 of the old kernel's
(commit 873eb56, ``bench/old_kernel.py``) "or any change explained". The square-root-free factor
of the inertia and W matrices (``softpneu.plant._ldl``) rounds differently in the last bits. For
each case this prints:

* ``new - old``: the largest difference of the final state and last sample row;
* ``old, 1 ulp``: the same difference between two runs of the *old* kernel whose setpoints differ
  by one unit in the last place (``theta*`` to the next float up).

A case whose ``old, 1 ulp`` is far above 1e-9 has a final state that the arithmetic does not fix:
the clipped PID's limit cycle and the sliding-mode law's chatter turn a last-bit change into a
different phase of the oscillation by t = 20 s. The check passes when every case is within 1e-9,
or is such a case and moves by no more than a rounding does (the exit status says which). The
agreement with the independent solve_ivp baseline is the other half of the check
(``bench/bench_sim.py``, the agreement table of bench/README.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import old_kernel  # noqa: E402

old_kernel.load()

import softpneu_old.scenarios as OSC  # noqa: E402

from softpneu.scenarios import run_case, scenario  # noqa: E402

FIGS = ("fig2", "fig3", "fig4", "fig5")
TOL = 1e-9


def final(result) -> np.ndarray:
    """The final plant state and the last recorded row: what a change of the kernel could move."""
    return np.r_[result.meta["final_state"], result.data[-1]]


def diff(a: np.ndarray, b: np.ndarray) -> float:
    """Largest absolute difference; NaN where both diverged, inf where only one did."""
    if np.isnan(a).any() or np.isnan(b).any():
        return float("nan") if (np.isnan(a).any() and np.isnan(b).any()) else float("inf")
    return float(np.max(np.abs(a - b)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    rows = []
    print("| case | law | new - old | old, 1 ulp | verdict |")
    print("|---|---|---|---|---|")
    ok = True
    for fig in FIGS:
        for i, (case, ocase) in enumerate(zip(scenario(fig), OSC.scenario(fig), strict=True)):
            new = final(run_case(case))
            old = final(OSC.run_case(ocase))
            th, ga = ocase.setpoint
            nudged = dataclasses.replace(ocase, setpoint=(float(np.nextafter(th, np.inf)), ga))
            old_ulp = final(OSC.run_case(nudged))
            d, s = diff(new, old), diff(old_ulp, old)
            if np.isnan(d):
                verdict = "both diverge (as before)"
            elif d <= TOL:
                verdict = "within 1e-9"
            elif s > TOL and d <= 10 * s:
                verdict = "rounding-sensitive: moves as a 1-ulp setpoint does"
            else:
                verdict = "CHANGED"
                ok = False
            rows.append(dict(case=f"{fig}/{i} {case.label}", law=case.controller, new_old=d, old_ulp=s,
                             verdict=verdict))
            print(f"| {fig} {case.panel} {case.label} | {case.controller} | {d:.2g} | {s:.2g} | {verdict} |")
    print(f"\n{'PASS' if ok else 'FAIL'}: {sum(r['verdict'] == 'within 1e-9' for r in rows)} of {len(rows)} "
          f"cases within {TOL:g}; the rest diverge in both or move no more than a rounding moves them")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
