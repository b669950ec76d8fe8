"""The MFPT's two solver paths on large lattice chains: SuperLU (``solver='direct'``) against
BiCGSTAB (``solver='krylov'``), through ``compassgait.mdp.mfpt.mfpt_matrices``.

The chain is synthetic, built to have the structure of a successor-lookup chain on a 4-D
walk-fitted grid: every state of a lattice of ``--shape`` moves to ``--successors`` states
scattered within ``--spread`` cells per axis (equal probabilities), with a drift along the
first axis towards its far face, falls (probability 0.3) from the near face and a leak of
1e-4 per step from the far face, so the MFPT is of order 1e5 steps. The direct solve runs in
a child process killed after ``--direct-timeout`` seconds (its fill-in, not its arithmetic,
is what grows).

    python benchmarks/mfpt_solvers.py [--shape 30 20 20 4] [--json PATH]

``auto_path`` says which of the two ``auto`` (the default every caller gets) takes: it
factorises only chains of at most ``DIRECT_MAX_STATES`` states with at most
``DIRECT_MAX_ROW_ENTRIES`` entries per row. ``--shape 16 16 15 4 --successors 48`` is a
chain below the state limit with an interpolated chain's row width (~45 entries per row),
where ``auto`` takes BiCGSTAB.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import resource
import time

import numpy as np
import scipy.sparse as sp

from compassgait.mdp.mfpt import direct_fits, mfpt_matrices


def lattice_chain(shape, successors: int, spread: int, seed: int = 0):
    """(Q [N, N] CSR, f [N]) of the synthetic chain described in the module doc."""
    rng = np.random.default_rng(seed)
    shape = tuple(int(v) for v in shape)
    n = int(np.prod(shape))
    coords = np.stack(np.unravel_index(np.arange(n), shape), 1)
    drift = rng.integers(-spread, spread + 1, size=(n, 4))
    drift[:, 0] = np.where(coords[:, 0] < shape[0] // 2, 1, 0)
    hi = np.array(shape) - 1
    cols = [np.ravel_multi_index(np.clip(coords + drift + rng.integers(-1, 2, (n, 4)), 0, hi).T,
                                 shape) for _ in range(successors)]
    stay = np.where(coords[:, 0] == 0, 0.7, 1.0)
    stay[coords[:, 0] == hi[0]] = 1.0 - 1e-4
    q = sp.csr_matrix((np.tile(stay / successors, successors),
                       (np.tile(np.arange(n), successors), np.concatenate(cols))), shape=(n, n))
    q.sum_duplicates()
    return q, 1.0 - np.asarray(q.sum(axis=1)).ravel()


def _timed(args, solver, out):
    q, f = lattice_chain(*args)
    t0 = time.perf_counter()
    r = mfpt_matrices(q, f, solver=solver)
    out.put({"seconds": time.perf_counter() - t0, "mfpt": float(r["mfpt"]),
             "iterations": int(r["iterations"]),
             "peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20})


def run(args, solver, timeout):
    return run_child(_timed, (args, solver), timeout)


def run_child(target, args: tuple, timeout: float) -> dict:
    """``target(*args, queue)`` in a spawned child; its dict, or ``{"seconds": None,
    "timed_out_after_s": timeout}`` when it is killed after ``timeout`` seconds."""
    out = mp.get_context("spawn").Queue()
    p = mp.get_context("spawn").Process(target=target, args=(*args, out))
    p.start()
    p.join(timeout)
    if p.is_alive():
        p.kill()
        p.join()
        return {"seconds": None, "timed_out_after_s": timeout}
    return out.get()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shape", type=int, nargs=4, default=[30, 20, 20, 4])
    ap.add_argument("--successors", type=int, default=17)
    ap.add_argument("--spread", type=int, default=3)
    ap.add_argument("--direct-timeout", type=float, default=300.0)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    chain = (a.shape, a.successors, a.spread)
    q, _ = lattice_chain(*chain)
    rec = {"states": int(q.shape[0]), "nnz": int(q.nnz), "shape": a.shape,
           "successors": a.successors, "spread": a.spread,
           "krylov": run(chain, "krylov", a.direct_timeout),
           "direct": run(chain, "direct", a.direct_timeout),
           "auto_path": "direct" if direct_fits(q) else "krylov"}
    k, d = rec["krylov"], rec["direct"]
    if k["seconds"] is not None and d["seconds"] is not None:
        rec["mfpt_rel_diff"] = abs(k["mfpt"] - d["mfpt"]) / d["mfpt"]
    print(f"{'solver':8s} {'seconds':>10s} {'MFPT':>14s}  ({rec['states']} states, "
          f"{rec['nnz']} nonzeros)")
    for name in ("krylov", "direct"):
        r = rec[name]
        sec = f"{r['seconds']:.2f}" if r["seconds"] is not None else \
            f"> {r['timed_out_after_s']:.0f}"
        print(f"{name:8s} {sec:>10s} {r.get('mfpt', float('nan')):14.6g}"
              + ("  (the 'auto' path)" if name == rec["auto_path"] else ""))
    if a.json:
        from compassgait.io import write_json

        write_json(a.json, rec)
    return rec


if __name__ == "__main__":
    main()
