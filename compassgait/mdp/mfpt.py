"""Mean first-passage time (Eq. 5.2) of a policy's Markov chain, accurate near lambda2 = 1.

For a policy pi the chain moves from s to next(s, pi(s), k) with probability p_k. Without the
fall state its transition matrix Q [N, N] is substochastic; lambda2 (the second eigenvalue of
the full chain, the first being the fall state's 1) is Q's Perron root and
MFPT = 1 / (1 - lambda2).

Computing 1 - lambda2 from an eigenvalue solver loses every digit when lambda2 is within
1e-12 of 1. Instead the quasi-stationary distribution nu (the left Perron vector of Q, sum 1)
is found by inverse iteration with a sparse LU factorisation of I - Q, and

    1 - lambda2 = sum_i nu_i f_i,    f_i = sum_k p_k [next(i, pi(i), k) = fall],

an exact identity for the exact nu that involves only small, positive quantities (no
cancellation). The expected number of steps until the fall from every state (counting the
step that falls) solves (I - Q) m = 1 with the same factorisation. States from which the
walker never falls with positive probability get m = inf; then lambda2 = 1 and MFPT = inf.

Chains of more than :data:`DIRECT_MAX_STATES` states, or with more than
:data:`DIRECT_MAX_ROW_ENTRIES` entries per row, are solved without a factorisation:
SuperLU's fill-in on a chain whose successors scatter over a 4-D grid (an interpolated or
successor-lookup chain on a walk-fitted grid) grows towards dense, and one 47,312-state chain
ran for more than 5 min at 16 GiB. There every solve is BiCGSTAB on (I - Q) (or its
transpose) to a relative residual of :data:`KRYLOV_RTOL` (SuperLU after all, with
:data:`FALLBACK_SPLU`, if it does not converge, as on a chain whose MFPT is beyond ~1e14),
followed by the same refinement, and the inverse iteration of nu, warm-started from its
previous iterate, stops at :data:`QSD_TOL_KRYLOV` (1 - lambda2 is then accurate to about
that, relative; ``solver=`` picks either path).

:func:`mfpt` is traceable (a ``jax.pure_callback`` into SciPy), so it ``vmap``s over
terrain probabilities and policies (the callback runs sequentially per batch element).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

from compassgait._validate import concrete
from compassgait.mdp.chain import PolicyChain
from compassgait.mdp.chain import chain_matrices as policy_chain_matrices
from compassgait.mdp.grid import FALL_STATE
from compassgait.mdp.table import TransitionTable
from compassgait.terrain import discrete

QSD_TOL = 1e-14
"""Inverse iteration stops when the L1 change of nu is below this."""
QSD_MAX_ITERS = 500
REFINE_STEPS = 3
"""Iterative-refinement steps of the per-state linear solve."""
DIRECT_MAX_STATES = 30_000
"""Largest chain (finite states) factorised by SuperLU; larger ones are solved by BiCGSTAB.
Above Table 5.1's 25,651 states, so every tensor-grid chain of the thesis stays direct."""
DIRECT_MAX_ROW_ENTRIES = 24.0
"""... and the most entries per row (on average) SuperLU gets: a nearest-bin (tensor) chain
has at most one per terrain height (17 for the thesis's heights) and its factors stay
sparse. An interpolated, successor-lookup or mesh chain has up to 5 per height, and SuperLU
fills its factors ~35-fold: measured on a 15,445-state successor-lookup chain of the
full-size continuous run (738,864 entries; 25.6 M in L + U), SuperLU's MFPT took 38 s and
BiCGSTAB's 0.40 s, the two MFPTs equal to 15 digits (docs/mdp.md, MFPT;
benchmarks/mfpt_saved_chains.py)."""
KRYLOV_RTOL = 1e-13
"""Relative residual of each BiCGSTAB solve (float64 leaves about 1e-16 per operation)."""
KRYLOV_MAXITER = 2_000
"""BiCGSTAB's iteration cap: a chain it solves at all converges within a few hundred (0.03 s
per solve on the 15,445-state chain of :data:`DIRECT_MAX_ROW_ENTRIES`); one singular to
float64 only stagnates, and each further 1,000 iterations on a 47,311-state chain cost
~3.5 s before the factorisation takes over."""
FALLBACK_SPLU = {"permc_spec": "MMD_AT_PLUS_A", "diag_pivot_thresh": 0.0,
                 "options": {"SymmetricMode": True}}
"""SuperLU's settings where BiCGSTAB does not converge: a minimum-degree ordering of
A^T + A and no row pivoting (I - Q is row diagonally dominant, so elimination without
pivoting is stable). Measured on a 47,311-state simplex chain of the full-size Fig. 5.6
(1.86 M entries, MFPT 3.7e17): 42 s to factorise against ~240 s with SuperLU's default
(COLAMD, partial pivoting); the whole MFPT 59 s against 294 s, equal to 13 digits."""
QSD_TOL_KRYLOV = 1e-11
"""Inverse-iteration stop (L1 change of nu) on the BiCGSTAB path: each solve is accurate to
about KRYLOV_RTOL times the conditioning, so QSD_TOL itself is below its noise floor."""
SOLVERS = ("auto", "direct", "krylov")


class _Krylov:
    """``solve(b, trans)`` of A = I - Q by BiCGSTAB (no factorisation: memory stays O(nnz)).
    ``x0`` warm-starts a solve; ``atol`` bounds the residual absolutely (a refinement's
    right-hand side is already tiny). Where BiCGSTAB does not converge (a chain so close to
    never falling that I - Q is singular to float64, MFPT beyond ~1e13), the chain is
    factorised after all (SuperLU) and every later solve uses the factors."""

    def __init__(self, a: sp.spmatrix):
        self.a = sp.csr_matrix(a)
        self.at = self.a.T.tocsr()
        self.lu = None

    def solve(self, b, trans: str = "N", x0=None, atol: float = 0.0) -> np.ndarray:
        if self.lu is not None:
            return self.lu.solve(b, trans=trans)
        a = self.at if trans == "T" else self.a
        with np.errstate(over="ignore", invalid="ignore"):  # a diverging solve is caught below
            x, info = spla.bicgstab(a, b, x0=x0, rtol=KRYLOV_RTOL, atol=atol,
                                    maxiter=KRYLOV_MAXITER)
            if info < 0 and x0 is not None:  # a breakdown, e.g. from a start that is exact
                x, info = spla.bicgstab(a, b, rtol=KRYLOV_RTOL, atol=atol,
                                        maxiter=KRYLOV_MAXITER)
        if info == 0 and np.all(np.isfinite(x)):
            return x
        self.lu = spla.splu(self.a.tocsc(), **FALLBACK_SPLU)
        return self.lu.solve(b, trans=trans)


class MFPTResult(eqx.Module):
    """mfpt: 1/(1 - lambda2) [steps] (inf if some class never falls); lambda2; one_minus_lambda2
    (computed directly, accurate to ~1e-15 relative); per_state [S]: expected steps to the fall
    from each state (0 for the fall state, inf where a fall is not certain); qsd [S]: the
    quasi-stationary distribution (0 on the fall state); iterations: inverse-iteration steps;
    mfpt_from_start: expected steps to the end from the chain's start (its start points
    weighted by their start weights; :func:`chain_mfpt` only, else None)."""

    mfpt: jnp.ndarray
    lambda2: jnp.ndarray
    one_minus_lambda2: jnp.ndarray
    per_state: jnp.ndarray
    qsd: jnp.ndarray
    iterations: jnp.ndarray
    mfpt_from_start: jnp.ndarray | None = None


def policy_chain(next_index, probs, policy):
    """The policy's successors [S, K] = next_index[s, policy[s], k] (traceable)."""
    s = jnp.arange(next_index.shape[0])
    return next_index[s, policy]


def chain_matrices(next_pi: np.ndarray, probs: np.ndarray):
    """(Q [N, N] CSR without the fall state, f [N] one-step fall probabilities) in NumPy."""
    next_pi = np.asarray(next_pi)[1:]
    probs = np.asarray(probs, dtype=np.float64)
    n, k = next_pi.shape
    rows = np.repeat(np.arange(n), k)
    cols = next_pi.ravel().astype(np.int64) - 1
    vals = np.tile(probs, n)
    keep = (cols >= 0) & (vals > 0)
    q = sp.csr_matrix((vals[keep], (rows[keep], cols[keep])), shape=(n, n))
    q.sum_duplicates()
    f = ((next_pi == FALL_STATE) * probs[None, :]).sum(axis=1)
    return q, f


def _can_reach(adj: sp.csr_matrix, targets: np.ndarray) -> np.ndarray:
    """Boolean [n]: nodes with a directed path (length >= 0) to any target node."""
    n = adj.shape[0]
    if not np.any(targets):
        return np.zeros(n, bool)
    # reverse graph plus a virtual source connected to every target
    rev = sp.bmat([[adj.T, sp.csr_matrix((n, 1))],
                   [sp.csr_matrix(targets[None, :].astype(float)), sp.csr_matrix((1, 1))]],
                  format="csr")
    order = csgraph.breadth_first_order(rev, n, directed=True, return_predecessors=False)
    out = np.zeros(n + 1, bool)
    out[order] = True
    return out[:n]


def _apply_i_minus_q(q: sp.csr_matrix, f: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(I - Q) m written as f_i m_i + sum_j Q_ij (m_i - m_j): no large cancelling terms.

    (Row i of Q sums to 1 - f_i.) This residual stays accurate when m ~ 1/(1 - lambda2) is
    huge, so refinement removes the error of the LU solve along the near-null direction.
    """
    rows = np.repeat(np.arange(q.shape[0]), np.diff(q.indptr))
    terms = q.data * (m[rows] - m[q.indices])
    return f * m + np.bincount(rows, weights=terms, minlength=q.shape[0])


def direct_fits(q: sp.csr_matrix) -> bool:
    """``solver='auto'``'s choice for the finite part Q [N, N] of a chain: True (SuperLU) for
    one small and sparse enough (:data:`DIRECT_MAX_STATES`, :data:`DIRECT_MAX_ROW_ENTRIES`),
    False (BiCGSTAB) otherwise."""
    n = q.shape[0]
    return n <= DIRECT_MAX_STATES and q.nnz <= DIRECT_MAX_ROW_ENTRIES * n


def mfpt_numpy(next_pi, probs) -> dict:
    """Host implementation of :func:`mfpt` on the policy chain ``next_pi [S, K]``."""
    return mfpt_matrices(*chain_matrices(next_pi, probs))


def mfpt_matrices(q: sp.csr_matrix, f: np.ndarray, solver: str = "auto") -> dict:
    """:func:`mfpt_numpy` for any substochastic chain: Q [N, N] (CSR, without the fall state)
    and its one-step fall probabilities f [N] (e.g. an interpolated operator's chain).
    ``solver``: 'direct' (SuperLU), 'krylov' (BiCGSTAB) or 'auto' (direct up to
    :data:`DIRECT_MAX_STATES` finite states with at most :data:`DIRECT_MAX_ROW_ENTRIES` entries
    per row; see the module doc)."""
    if solver not in SOLVERS:
        raise ValueError(f"solver={solver!r}: must be one of {SOLVERS}")
    q = sp.csr_matrix(q)
    f = np.asarray(f, np.float64)
    n = q.shape[0]
    per = np.full(n, np.inf)
    nu = np.zeros(n)
    adj = (q > 0).astype(np.float64).tocsr()
    can_fall = _can_reach(adj, f > 0)
    never = ~can_fall
    infinite = _can_reach(adj, never)
    fin = ~infinite
    iters = 0
    if np.any(fin):
        idx = np.flatnonzero(fin)
        q_ff = q[idx][:, idx].tocsr()
        a = (sp.identity(idx.size, format="csc") - q_ff).tocsc()
        krylov = solver == "krylov" or (solver == "auto" and not direct_fits(q_ff))
        lu = _Krylov(a) if krylov else spla.splu(a)
        ones = np.ones(idx.size)
        m = lu.solve(ones)
        # the first solve's residual bound, absolute: a correction is solved to it, not to a
        # relative residual of its own tiny right-hand side (below float64's noise there)
        floor = {"atol": KRYLOV_RTOL * np.sqrt(idx.size)} if krylov else {}
        for _ in range(REFINE_STEPS):  # iterative refinement with a cancellation-free residual
            m = m + lu.solve(ones - _apply_i_minus_q(q_ff, f[idx], m), **floor)
        per[idx] = m
    if np.any(never):
        one_minus = 0.0
    else:
        lu_full = lu  # every state is finite here
        v = np.full(n, 1.0 / n)
        tol, scale = QSD_TOL_KRYLOV if krylov else QSD_TOL, None
        for iters in range(1, QSD_MAX_ITERS + 1):  # noqa: B007
            if krylov:  # A^-T v ~ v / (1 - lambda2) near convergence: start from the last one
                w = lu_full.solve(v, trans="T", x0=None if scale is None else v * scale)
            else:
                w = lu_full.solve(v, trans="T")
            w = np.abs(w)
            scale = w.sum()
            w /= scale
            change = np.abs(w - v).sum()
            v = w
            if change < tol:
                break
        nu = v
        one_minus = float(nu @ f)
    mfpt_val = np.inf if one_minus <= 0 else 1.0 / one_minus
    return {"mfpt": mfpt_val, "lambda2": 1.0 - one_minus, "one_minus_lambda2": one_minus,
            "per_state": np.concatenate([[0.0], per]), "qsd": np.concatenate([[0.0], nu]),
            "iterations": iters}


def _host(next_pi, probs):
    r = mfpt_numpy(np.asarray(next_pi), np.asarray(probs))
    return (np.float64(r["mfpt"]), np.float64(r["lambda2"]), np.float64(r["one_minus_lambda2"]),
            r["per_state"].astype(np.float64), r["qsd"].astype(np.float64),
            np.int32(r["iterations"]))


def mfpt_from_chain(next_pi, probs) -> MFPTResult:
    """:func:`mfpt` for a policy chain ``next_pi [S, K]`` (traceable, vmappable)."""
    s = next_pi.shape[0]
    f64 = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    shapes = (jax.ShapeDtypeStruct((), f64), jax.ShapeDtypeStruct((), f64),
              jax.ShapeDtypeStruct((), f64), jax.ShapeDtypeStruct((s,), f64),
              jax.ShapeDtypeStruct((s,), f64), jax.ShapeDtypeStruct((), jnp.int32))
    out = jax.pure_callback(_host, shapes, next_pi, probs, vmap_method="sequential")
    return MFPTResult(*out)


def chain_mfpt(chain: PolicyChain) -> MFPTResult:
    """MFPT of any :class:`~compassgait.mdp.chain.PolicyChain` (host side, NumPy/SciPy):
    the quasi-stationary MFPT 1 / (1 - lambda2), lambda2, per_state [N + 1] (expected steps
    to the end from each point, counting the step that ends), qsd [N + 1] and
    ``mfpt_from_start`` (the start points' per_state weighted by their start weights; nan
    when the chain has no start). An end is a fall or a grid exit alike: what ended a walk is
    :func:`compassgait.mdp.chain.end_mass`'s answer."""
    if not isinstance(chain, PolicyChain):
        raise ValueError("chain: expected a compassgait.mdp.chain.PolicyChain")
    m = mfpt_matrices(*policy_chain_matrices(chain))
    per = np.asarray(m["per_state"])
    si, sw = np.asarray(chain.start_index), np.asarray(chain.start_weight)
    ok = sw > 0
    start = float(np.sum(sw[ok] * per[si[ok]])) if np.any(ok) else float("nan")
    return MFPTResult(mfpt=m["mfpt"], lambda2=m["lambda2"],
                      one_minus_lambda2=m["one_minus_lambda2"], per_state=m["per_state"],
                      qsd=m["qsd"], iterations=m["iterations"], mfpt_from_start=start)


def mfpt(table: TransitionTable | PolicyChain, probs=None, policy=None) -> MFPTResult:
    """MFPT, lambda2 and expected steps to fall per state for ``policy [S]`` (see module doc).

    ``mfpt(chain)`` with a :class:`~compassgait.mdp.chain.PolicyChain` (any evaluator's
    chain) is :func:`chain_mfpt`; ``mfpt(table, probs, policy)`` is traceable (vmap over
    probs and policies)."""
    if isinstance(table, PolicyChain):
        if probs is not None or policy is not None:
            raise ValueError("probs, policy: a PolicyChain carries its own; pass mfpt(chain)")
        return chain_mfpt(table)
    if not isinstance(table, TransitionTable):
        raise ValueError("table: expected a compassgait.mdp.TransitionTable or PolicyChain")
    if probs is None or policy is None:
        raise ValueError("probs, policy: required with a TransitionTable")
    p = concrete(probs)
    if p is not None:
        discrete(p, np.asarray(table.heights))
    pol = concrete(policy)
    if pol is not None:
        if pol.shape != (table.n_states,):
            raise ValueError(f"policy: expected shape [S] = [{table.n_states}], got {pol.shape}")
        if np.any(pol < 0) or np.any(pol >= table.n_actions):
            raise ValueError(f"policy: action indices must lie in [0, {table.n_actions})")
    next_pi = policy_chain(table.next_index, probs, jnp.asarray(policy))
    return mfpt_from_chain(next_pi, jnp.asarray(probs))


def mfpt_batch(table: TransitionTable, probs, policies) -> MFPTResult:
    """MFPT of B policies at once: probs [K] or [B, K], policies [S] or [B, S] (batched
    inputs share B). Returns :class:`MFPTResult` with a leading [B] axis (mfpt [B],
    per_state [B, S], ...). Host side (NumPy/SciPy, one sparse LU per policy); the policy
    chains are cut from the table once, so this is what a roughness or weight sweep calls
    after :func:`compassgait.mdp.value_iteration.value_iteration` on the same batch.
    """
    if not isinstance(table, TransitionTable):
        raise ValueError("table: expected a compassgait.mdp.TransitionTable")
    p = np.atleast_2d(np.asarray(probs, np.float64))
    pol = np.atleast_2d(np.asarray(policies))
    if p.ndim != 2 or p.shape[1] != table.n_heights:
        raise ValueError(f"probs: expected [K] or [B, K] with K = {table.n_heights}, got "
                         f"{np.shape(probs)}")
    p = np.stack([discrete(row, np.asarray(table.heights)) for row in p])
    if pol.ndim != 2 or pol.shape[1] != table.n_states:
        raise ValueError(f"policies: expected [S] or [B, S] with S = {table.n_states}, got "
                         f"{np.shape(policies)}")
    if np.any(pol < 0) or np.any(pol >= table.n_actions):
        raise ValueError(f"policies: action indices must lie in [0, {table.n_actions})")
    n_b = max(p.shape[0], pol.shape[0])
    if {p.shape[0], pol.shape[0]} - {1, n_b}:
        raise ValueError(f"probs, policies: batch sizes differ ({p.shape[0]} vs "
                         f"{pol.shape[0]})")
    nxt = np.asarray(table.next_index)
    rows = np.arange(table.n_states)
    out = []
    for b in range(n_b):
        pb = p[b if p.shape[0] > 1 else 0]
        pi = pol[b if pol.shape[0] > 1 else 0]
        out.append(mfpt_numpy(nxt[rows, pi], pb))
    f64 = np.float64
    return MFPTResult(mfpt=jnp.asarray([r["mfpt"] for r in out], f64),
                      lambda2=jnp.asarray([r["lambda2"] for r in out], f64),
                      one_minus_lambda2=jnp.asarray([r["one_minus_lambda2"] for r in out], f64),
                      per_state=jnp.asarray(np.stack([r["per_state"] for r in out])),
                      qsd=jnp.asarray(np.stack([r["qsd"] for r in out])),
                      iterations=jnp.asarray([r["iterations"] for r in out], jnp.int32))


__all__ = ["DIRECT_MAX_ROW_ENTRIES", "DIRECT_MAX_STATES", "FALLBACK_SPLU", "KRYLOV_MAXITER",
           "KRYLOV_RTOL", "MFPTResult", "QSD_TOL_KRYLOV", "SOLVERS", "chain_matrices",
           "chain_mfpt", "direct_fits", "mfpt", "mfpt_batch", "mfpt_from_chain",
           "mfpt_matrices", "mfpt_numpy", "policy_chain"]
