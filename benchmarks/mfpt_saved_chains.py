"""MFPT solver paths on chains saved from a real run, through
``compassgait.mdp.mfpt.mfpt_matrices``.

Two steps:

    python benchmarks/mfpt_saved_chains.py capture DIR -- <experiments/continuous.py args>
    python benchmarks/mfpt_saved_chains.py time DIR/c000.npz ... [--json PATH]
        [--solvers auto direct] [--timeout 600]

``capture`` runs the continuous experiment with ``mfpt_matrices`` wrapped so that every
chain it solves is saved first (``DIR/cNNN.npz``: Q [N, N] as CSR arrays and f [N]), with
the experiment's own solve time printed. ``time`` solves saved chains with each solver, one
child process per solve (killed after ``--timeout`` seconds), and prints and writes states,
entries, seconds, the QSD MFPT and the largest finite per-state expected steps per solver
(for a chain that mixes, the two are close: the per-state solve resolves the chain only
where they are).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from compassgait.mdp import mfpt as mfpt_mod

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mfpt_solvers import run_child  # noqa: E402  (the sibling benchmark's child runner)


def save_chain(path, q, f) -> None:
    """Write Q (CSR) and f to ``path`` (.npz)."""
    q = sp.csr_matrix(q)
    np.savez(path, data=q.data, indices=q.indices, indptr=q.indptr, shape=q.shape,
             f=np.asarray(f, np.float64))


def load_chain(path):
    """(Q [N, N] CSR, f [N]) saved by :func:`save_chain`."""
    with np.load(path) as z:
        q = sp.csr_matrix((z["data"], z["indices"], z["indptr"]), shape=tuple(z["shape"]))
        return q, z["f"]


def capture(directory: Path, argv: list[str]) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    real = mfpt_mod.mfpt_matrices
    count = [0]

    def wrapped(q, f, solver="auto"):
        path = directory / f"c{count[0]:03d}.npz"
        count[0] += 1
        save_chain(path, q, f)
        t0 = time.perf_counter()
        r = real(q, f, solver)
        print(f"[capture] {path.name}: {sp.csr_matrix(q).shape[0]} states, MFPT "
              f"{r['mfpt']:.6g} in {time.perf_counter() - t0:.2f} s", flush=True)
        return r

    mfpt_mod.mfpt_matrices = wrapped
    from compassgait.experiments import continuous

    continuous.main(argv)


def _timed(path, solver, out):
    q, f = load_chain(path)
    t0 = time.perf_counter()
    r = mfpt_mod.mfpt_matrices(q, f, solver=solver)
    per = np.asarray(r["per_state"])[1:]
    per = per[np.isfinite(per)]
    out.put({"seconds": time.perf_counter() - t0, "mfpt": float(r["mfpt"]),
             "iterations": int(r["iterations"]),
             "per_state_max": float(per.max()) if per.size else None})


def run(path, solver, timeout):
    return run_child(_timed, (path, solver), timeout)


def time_chains(paths, solvers, timeout, json_path=None) -> list[dict]:
    rows = []
    print(f"{'chain':10s} {'states':>8s} {'entries':>10s} {'auto path':>9s} "
          + " ".join(f"{s + ' [s]':>12s} {s + ' MFPT':>16s}" for s in solvers))
    for path in paths:
        q, _ = load_chain(path)
        n = q.shape[0]
        row = {"chain": Path(path).name, "states": int(n), "entries": int(q.nnz),
               "auto_path": "direct" if mfpt_mod.direct_fits(q) else "krylov"}
        for s in solvers:
            row[s] = run(path, s, timeout)
        rows.append(row)
        cells = []
        for s in solvers:
            r = row[s]
            sec = f"{r['seconds']:.2f}" if r["seconds"] is not None else \
                f"> {r['timed_out_after_s']:.0f}"
            cells.append(f"{sec:>12s} {r.get('mfpt', float('nan')):16.10g}")
        print(f"{row['chain']:10s} {n:8d} {q.nnz:10d} {row['auto_path']:>9s} " + " ".join(cells),
              flush=True)
    if json_path:
        from compassgait.io import write_json

        write_json(json_path, {"chains": rows, "solvers": list(solvers),
                               "timeout_s": timeout})
    return rows


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["capture"]:
        if len(argv) < 2:
            raise SystemExit("capture: give DIR, then -- and the experiment's arguments")
        rest = argv[2:]
        capture(Path(argv[1]), rest[1:] if rest[:1] == ["--"] else rest)
        return None
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=["time"])
    ap.add_argument("chains", nargs="+")
    ap.add_argument("--solvers", nargs="+", default=["auto", "direct"],
                    choices=list(mfpt_mod.SOLVERS))
    ap.add_argument("--timeout", type=float, default=600.0)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    return time_chains(a.chains, a.solvers, a.timeout, a.json)


if __name__ == "__main__":
    main()
