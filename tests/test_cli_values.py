"""The CLI's table and solve subcommands on a tiny grid, with their output values checked against
dense NumPy solves built straight from the saved .npz arrays (not the library's VI or MFPT)."""

import json

import numpy as np
from scipy.stats import norm

from compassgait.cli import main

GAMMA = 0.9


def _gaussian_probs(sigma, heights):
    """The thesis's binning (digest §5) by hand: bin edges at midpoints, normal CDF."""
    h = np.asarray(heights)
    order = np.argsort(h)  # the table may list heights in any order
    hs = h[order]
    edges = np.concatenate([[-np.inf], (hs[1:] + hs[:-1]) / 2, [np.inf]])
    ps = np.diff(norm.cdf(edges / sigma))
    ps[ps < 1e-4] = 0.0  # the 1e-4 cutoff of compassgait.terrain
    p = np.empty_like(ps)
    p[order] = ps / ps.sum()
    return p


def test_table_then_solve_match_dense_solves(tmp_path, capsys):
    out = tmp_path / "t.npz"
    assert main(["table", "--out", str(out), "--stride", "8", "--max-step-time", "0.6"]) == 0
    z = np.load(out)
    nxt, heights = z["next_index"], z["heights"]
    s_n, a_n, _ = nxt.shape
    assert s_n == 1 + 3 * 2 * 2 * 2 and a_n == 9  # Table 5.1 at stride 8: 3 x 2 x 2 x 2 states
    js = tmp_path / "s.json"
    assert main(["solve", "--table", str(out), "--sigma", "0.01", "--json", str(js)]) == 0
    r = json.loads(js.read_text())
    p = _gaussian_probs(0.01, heights)
    pol = np.asarray(r["policy"])
    rows = np.arange(s_n)
    nxt_pi = nxt[rows, pol]                                   # [S, K]
    # policy evaluation of Eq. 5.3 (cost -1 per successful step, V(fall) = 0) by a dense solve
    P = np.zeros((s_n, s_n))
    for k in range(len(p)):
        np.add.at(P, (rows, nxt_pi[:, k]), p[k])
    P[:, 0] = 0.0
    c = -(p * (nxt_pi != 0)).sum(1)
    c[0] = 0.0
    v = np.linalg.solve(np.eye(s_n) - GAMMA * P, c)
    # VI stops at max|dV| < 1e-10: |V - V*| <= 1e-10 * 0.9 / 0.1 = 9e-10
    np.testing.assert_allclose(r["values"], v, atol=2e-9)
    # the policy is greedy for those values (Bellman optimality, 1e-8 slack for ties)
    q = -(p * (nxt != 0)).sum(2) + GAMMA * (v[nxt] * p).sum(2)
    assert np.all(q[rows, pol] <= q.min(1) + 1e-8)
    # MFPT = 1 / (1 - lambda2): lambda2 = spectral radius of the policy chain on grid states
    lam = np.max(np.abs(np.linalg.eigvals(P[1:, 1:])))
    if lam < 1.0 - 1e-9:
        np.testing.assert_allclose(r["mfpt"], 1.0 / (1.0 - lam), rtol=1e-6)
    else:
        assert r["mfpt"] > 1e12  # a closed class that never falls
    assert "MFPT" in capsys.readouterr().out
