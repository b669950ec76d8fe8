"""The factorisation-free MFPT path (BiCGSTAB) against dense linear algebra.

Chains above ``DIRECT_MAX_STATES`` states are solved without SuperLU. On chains small enough
for a dense eigen-solve and a dense linear solve (the oracles, NumPy's LAPACK), both solver
paths must give the same MFPT, lambda2, per-state expected steps and quasi-stationary
distribution; ``'auto'`` must switch path at the documented size and row width.
"""

import numpy as np
import pytest
import scipy.sparse as sp

from compassgait.mdp import mfpt as mfpt_mod
from compassgait.mdp.mfpt import mfpt_matrices


def _local_chain(seed, n_side=6, leak=1e-4, k=9):
    """A substochastic chain over a 4-D lattice [n_side^4] whose k successors scatter over a
    neighbourhood (the structure that fills SuperLU's factors), with falls from one face and
    a small leak elsewhere: MFPT of order 1/leak, so lambda2 is close to 1."""
    rng = np.random.default_rng(seed)
    shape = (n_side,) * 4
    n = n_side ** 4
    coords = np.stack(np.unravel_index(np.arange(n), shape), 1)
    cols = [np.ravel_multi_index(np.clip(coords + rng.integers(-2, 3, (n, 4)), 0, n_side - 1).T,
                                 shape) for _ in range(k)]
    stay = np.where(coords[:, 0] == 0, 0.7, 1.0 - leak) / k
    q = sp.csr_matrix((np.tile(stay, k), (np.tile(np.arange(n), k), np.concatenate(cols))),
                      shape=(n, n))
    q.sum_duplicates()
    return q, 1.0 - np.asarray(q.sum(axis=1)).ravel()


@pytest.mark.parametrize("seed", [0, 1])
def test_krylov_and_direct_match_the_dense_solves(seed):
    q, f = _local_chain(seed)
    dense = q.toarray()
    m_dense = np.linalg.solve(np.eye(q.shape[0]) - dense, np.ones(q.shape[0]))
    ev, vl = np.linalg.eig(dense.T)
    top = np.argmax(ev.real)
    nu = np.abs(vl[:, top].real)
    nu /= nu.sum()
    lam = ev[top].real
    for solver in ("direct", "krylov"):
        r = mfpt_matrices(q, f, solver=solver)
        # float64 dense solves of a problem with condition ~MFPT ~1e4: ~1e-12 relative
        np.testing.assert_allclose(r["per_state"][1:], m_dense, rtol=1e-9)
        np.testing.assert_allclose(r["qsd"][1:], nu, rtol=1e-7, atol=1e-12)
        # the eigen-solver's lambda2 carries ~1e-15 absolute, i.e. ~1e-11 of 1 - lambda2
        assert abs(r["one_minus_lambda2"] - (1.0 - lam)) <= 1e-9 * (1.0 - lam)
    a, b = (mfpt_matrices(q, f, solver=s) for s in ("direct", "krylov"))
    # the two paths agree far below the dense oracle's own error (QSD_TOL_KRYLOV ~1e-11)
    assert abs(a["mfpt"] - b["mfpt"]) <= 1e-9 * a["mfpt"]


def test_auto_switches_to_krylov_above_the_direct_limit(monkeypatch):
    q, f = _local_chain(3, n_side=4)
    calls = []
    real = mfpt_mod.spla.splu
    monkeypatch.setattr(mfpt_mod.spla, "splu", lambda a: calls.append(a.shape) or real(a))
    mfpt_matrices(q, f)
    assert calls == [q.shape]  # 256 states: factorised
    monkeypatch.setattr(mfpt_mod, "DIRECT_MAX_STATES", q.shape[0] - 1)
    r = mfpt_matrices(q, f)
    assert calls == [q.shape] and np.isfinite(r["mfpt"])  # no factorisation above the limit


def test_auto_switches_to_krylov_for_dense_rows(monkeypatch):
    """Two chains of the same 256 states: 9 successors per row (a nearest-bin chain's width)
    are factorised, 40 per row (an interpolated chain's: ~5 per height) are not."""
    calls = []
    real = mfpt_mod.spla.splu
    monkeypatch.setattr(mfpt_mod.spla, "splu", lambda a: calls.append(a.shape) or real(a))
    q, f = _local_chain(3, n_side=4, k=9)
    assert q.nnz <= mfpt_mod.DIRECT_MAX_ROW_ENTRIES * q.shape[0]
    mfpt_matrices(q, f)
    assert calls == [q.shape]
    q, f = _local_chain(3, n_side=4, k=40)
    assert q.nnz > mfpt_mod.DIRECT_MAX_ROW_ENTRIES * q.shape[0]
    direct = mfpt_matrices(q, f, solver="direct")
    calls.clear()
    r = mfpt_matrices(q, f)
    assert calls == []  # BiCGSTAB, no factorisation
    # both paths to the Krylov path's accuracy (QSD_TOL_KRYLOV = 1e-11 on nu's L1 change)
    assert r["mfpt"] == pytest.approx(direct["mfpt"], rel=1e-9)


def test_unknown_solver_is_refused():
    q, f = _local_chain(0, n_side=3)
    with pytest.raises(ValueError, match="solver='lu': must be one of"):
        mfpt_matrices(q, f, solver="lu")


def test_a_solve_that_does_not_converge_falls_back_to_the_factorisation(monkeypatch):
    """Where BiCGSTAB stops unconverged (here: capped at 2 iterations; in use, a chain so close
    to never falling that I - Q is singular to float64), the Krylov path factorises the chain
    and answers as the direct path does, instead of failing or returning nan."""
    q, f = _local_chain(4, n_side=4)
    direct = mfpt_matrices(q, f, solver="direct")
    calls = []
    real = mfpt_mod.spla.splu
    monkeypatch.setattr(mfpt_mod.spla, "splu",
                        lambda a, **kw: calls.append((a.shape, kw)) or real(a, **kw))
    monkeypatch.setattr(mfpt_mod, "KRYLOV_MAXITER", 2)
    kr = mfpt_matrices(q, f, solver="krylov")
    # factorised once (with the fallback's ordering), then reused for every later solve
    assert calls == [(q.shape, mfpt_mod.FALLBACK_SPLU)]
    # an exact factorisation like the direct path's, in another ordering: the two agree to
    # round-off (float64, refined); only the QSD stop differs (QSD_TOL_KRYLOV)
    assert kr["mfpt"] == pytest.approx(direct["mfpt"], rel=1e-9)
    np.testing.assert_allclose(kr["per_state"], direct["per_state"], rtol=1e-12)
