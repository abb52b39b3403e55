"""The Fig. 2-5 final states of two trees, bit for bit (``np.array_equal``), each computed by its own interpreter.

    /work/venv/bin/python bench/same_final_states.py save /tmp/main.npz     # in the other tree's venv
    .venv/bin/python bench/same_final_states.py save /tmp/this.npz          # in this one
    python bench/same_final_states.py compare /tmp/main.npz /tmp/this.npz   # exit 1 on any difference

``save`` runs every case of ``softpneu.scenarios.scenario(fig)`` for Fig. 2-5 with whatever
``softpneu`` the interpreter imports, and stores each case's final plant state and last sample row.
Unlike ``check_final_states.py`` (the old kernel side by side, within 1e-9), this asks a change that
should not touch the arithmetic (how the loop is compiled) for the very same bits.
"""

from __future__ import annotations

import sys

import numpy as np

FIGS = ("fig2", "fig3", "fig4", "fig5")


def save(path: str) -> None:
    import softpneu
    from softpneu.scenarios import run_case, scenario

    out = {}
    for fig in FIGS:
        for i, case in enumerate(scenario(fig)):
            r = run_case(case)
            out[f"{fig}/{i}/{case.label}"] = np.r_[r.meta["final_state"], r.data[-1]]
    np.savez(path, **out)
    print(f"{len(out)} cases from {softpneu.__file__} -> {path}")


def compare(a: str, b: str) -> int:
    A, B = np.load(a), np.load(b)
    bad = 0
    if sorted(A.files) != sorted(B.files):
        print("different cases:", sorted(set(A.files) ^ set(B.files)))
        return 1
    for k in A.files:
        same = np.array_equal(A[k], B[k], equal_nan=True)  # a diverged (unclipped) case ends in NaN in both
        bad += not same
        extra = "" if same else f"  max |diff| {np.max(np.abs(A[k] - B[k])):.3g}"
        print(f"{'same' if same else 'DIFFERENT':9} {k}{extra}")
    print(f"{len(A.files) - bad} of {len(A.files)} bit-identical")
    return 1 if bad else 0


if __name__ == "__main__":
    if sys.argv[1:2] == ["save"] and len(sys.argv) == 3:
        save(sys.argv[2])
    elif sys.argv[1:2] == ["compare"] and len(sys.argv) == 4:
        sys.exit(compare(sys.argv[2], sys.argv[3]))
    else:
        sys.exit(__doc__)
