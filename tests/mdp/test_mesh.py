"""The mesh chain (compassgait.mdp.mesh) against independent oracles: gambler's-ruin closed forms
on a lattice walk, a dense NumPy solve, a NumPy Monte Carlo of a continuous toy map, brute-force
nearest points, and on the model the closed loop's own lookup and end-probability functions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from compassgait.mdp.mesh import (
    END_INDEX,
    Mesh,
    PolicyMesh,
    build_mesh,
    grid_scale,
    mesh_exit_mass,
    mesh_matrices,
    mesh_mfpt,
    mesh_snap_ratio,
    mesh_summary,
    mesh_walks,
    policy_mesh,
)


def _lattice(n=5, p=0.3, d=1.0):
    """x' = x + h, h in {-d, 0, d} w.p. (p, 1 - 2p, p); the walk ends past (n + 1/2) d."""
    probs = np.array([p, 1.0 - 2.0 * p, p])

    def fn(x):
        xn = x[:, None, :] + np.array([-d, 0.0, d])[None, :, None]
        ones = np.ones(xn.shape[:2])
        return {"end": np.abs(xn[..., 0]) > (n + 0.5) * d, "next_state": xn,
                "distance": ones, "duration": ones, "energy": ones}

    return fn, probs


def test_lattice_walk_matches_gamblers_ruin():
    n, p = 5, 0.3
    fn, probs = _lattice(n, p)
    mesh = build_mesh(fn, [0.0], probs, radius=0.4)
    # a radius below the lattice step: the mesh is the lattice itself, every snap exact
    assert mesh.n_points == 2 * n + 1
    assert sorted(mesh.points[1:, 0]) == list(np.arange(-n, n + 1.0))
    assert np.all(mesh.snap == 0.0)
    m = mesh_mfpt(mesh, probs)
    # closed forms on 2n + 1 interior points: the substochastic matrix (1 - 2p) I + p (shift up
    # + down) has Perron root 1 - 2p + 2p cos(pi / (2n + 2)); from the middle the expected
    # exit time is (n + 1)^2 / (2p). float64 sparse LU: 1e-9 relative.
    lam = 1.0 - 2.0 * p + 2.0 * p * np.cos(np.pi / (2 * n + 2))
    assert m["mfpt"] == pytest.approx(1.0 / (1.0 - lam), rel=1e-9)
    assert m["mfpt_from_start"] == pytest.approx((n + 1) ** 2 / (2.0 * p), rel=1e-9)
    # walks on the chain: a walk counts its successful steps, i.e. the exit time minus one;
    # the exit time's variance from the middle of the interval is below 2/3 (n + 1)^4 / (2p)^2,
    # so 4 standard errors of 4000 walkers bound the mean
    w = 4000
    st = mesh_walks(jax.random.PRNGKey(0), mesh, probs, w, target_m=np.inf, max_steps=2000)
    assert bool(np.all(np.asarray(st.fell)))  # every walk ends well before 2000 steps
    mean = float(np.mean(np.asarray(st.steps)))
    se = np.sqrt(2.0 / 3.0) * (n + 1) ** 2 / (2.0 * p) / np.sqrt(w)
    assert abs(mean - ((n + 1) ** 2 / (2.0 * p) - 1.0)) < 4.0 * se


def test_a_drift_slower_than_the_radius_is_erased_and_the_snap_ratio_says_so():
    """x' = x + 1/8 (one height), ending past 1: the walk ends at step 9 (1/8 is exact in
    binary). A radius of 1/2 snaps every successor back to the start (a chain that never
    ends, snap / move = 1); a radius below the drift reproduces the 9 steps exactly."""

    def fn(x):
        xn = x[:, None, :] + 0.125
        return {"end": xn[..., 0] > 1.0, "next_state": xn}

    coarse = build_mesh(fn, [0.0], [1.0], radius=0.5)
    assert coarse.n_points == 1
    m = mesh_mfpt(coarse, [1.0])
    assert np.isinf(m["mfpt"])
    assert mesh_snap_ratio(coarse, [1.0], [0.0, 1.0]) == pytest.approx(1.0, rel=1e-12)
    fine = build_mesh(fn, [0.0], [1.0], radius=0.1)
    assert fine.n_points == 9  # 0, 1/8, ..., 1
    assert mesh_mfpt(fine, [1.0])["mfpt_from_start"] == pytest.approx(9.0, rel=1e-12)
    assert mesh_snap_ratio(fine, [1.0], np.ones(10)) == 0.0
    fn_l, probs = _lattice()
    lat = build_mesh(fn_l, [0.0], probs, radius=0.4)
    assert mesh_snap_ratio(lat, probs, mesh_mfpt(lat, probs)["qsd"]) == 0.0


A_MAP = np.array([[0.7, -0.3], [0.25, 0.8]])  # a contracting rotation (|eig| ~ 0.77)
H2 = np.array([[0.0, 0.0], [0.4, 0.0], [-0.4, 0.1], [0.0, 0.4], [0.3, -0.3], [9.0, 9.0]])
P2 = np.array([0.3, 0.2, 0.2, 0.15, 0.15, 0.0])  # the last height never happens
L2 = 1.2


def _map2(x):
    xn = x[:, None, :] @ A_MAP.T + H2[None]
    return {"end": np.max(np.abs(xn), axis=-1) > L2, "next_state": xn}


def test_mesh_invariants_on_a_contracting_map():
    r = 0.15
    mesh = build_mesh(_map2, [0.1, -0.2], P2, radius=r, scale=[1.0, 1.0])
    assert isinstance(mesh, PolicyMesh) and Mesh is PolicyMesh  # the deprecated alias still works
    pts = mesh.points[1:]
    xn = mesh.extra["next_state"][1:]
    live = P2 > 0
    assert mesh.n_points > 10
    # Saglam & Byl's rule: no two mesh points within the radius
    dd = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    assert np.min(dd + np.eye(len(pts)) * 1e9) > r
    # every point but the start is a successor of a point, exactly
    flat = xn[:, live].reshape(-1, 2)
    to_succ = np.min(np.linalg.norm(pts[1:, None] - flat[None], axis=-1), axis=1)
    assert np.all(to_succ == 0.0)
    # each successor snaps to its nearest point (brute force), within the radius where it can
    # happen; ends go to the end state
    end = mesh.end[1:]
    dist = np.linalg.norm(xn[:, :, None] - pts[None, None], axis=-1)  # [M, K, M]
    want = np.argmin(dist, axis=-1) + 1
    idx = mesh.index[1:]
    assert np.all(idx[end] == END_INDEX)
    assert np.array_equal(idx[~end], want[~end])
    assert np.all(mesh.snap[1:][~end & live[None]] <= r)
    # the never-happening height leaves the box: its successors end and are never meshed
    assert np.all(end[:, -1])


def test_mesh_mfpt_matches_a_dense_solve():
    mesh = build_mesh(_map2, [0.1, -0.2], P2, radius=0.2, scale=[1.0, 1.0])
    m_n = mesh.n_points
    q = np.zeros((m_n, m_n))  # by loops from the definition
    f = np.zeros(m_n)
    for i in range(m_n):
        for k in range(P2.size):
            j = mesh.index[i + 1, k]
            if j == END_INDEX:
                f[i] += P2[k]
            else:
                q[i, j - 1] += P2[k]
    qs, fs = mesh_matrices(mesh, P2)
    np.testing.assert_allclose(qs.toarray(), q, atol=1e-15)
    np.testing.assert_allclose(fs, f, atol=1e-15)
    res = mesh_mfpt(mesh, P2)
    per = np.linalg.solve(np.eye(m_n) - q, np.ones(m_n))
    lam = np.max(np.abs(np.linalg.eigvals(q)))
    # dense LAPACK vs sparse LU with refinement; the eigenvalue is well separated: 1e-8
    np.testing.assert_allclose(res["per_state"][1:], per, rtol=1e-8)
    assert res["mfpt"] == pytest.approx(1.0 / (1.0 - lam), rel=1e-8)
    assert res["mfpt_from_start"] == pytest.approx(per[0], rel=1e-8)


def test_mesh_mfpt_converges_to_the_monte_carlo_of_a_continuous_map():
    """x' = a x + h_k (9 heights) with an end past |x| > 0.7: the reachable set is a continuum
    (no lattice), so every snap is an error; a fine mesh must reproduce the map's exit time."""
    a_coef, lim = 0.8, 0.7
    heights = np.linspace(-0.4, 0.4, 9)
    probs = np.exp(-0.5 * (heights / 0.2) ** 2)
    probs /= probs.sum()

    def fn(x):
        xn = a_coef * x[:, None, :] + heights[None, :, None]
        return {"end": np.abs(xn[..., 0]) > lim, "next_state": xn}

    mesh = build_mesh(fn, [0.0], probs, radius=1e-3)
    mesh_t = mesh_mfpt(mesh, probs)["mfpt_from_start"]
    rng = np.random.default_rng(0)
    w = 40_000
    x = np.zeros(w)
    t = np.zeros(w)
    alive = np.ones(w, bool)
    while alive.any():
        x = np.where(alive, a_coef * x + rng.choice(heights, size=w, p=probs), x)
        t += alive
        alive &= np.abs(x) <= lim
    mc, se = t.mean(), t.std() / np.sqrt(w)
    assert 5.0 < mc < 500.0  # a rare-ish end, not the first step
    # 4 Monte Carlo standard errors plus a 1 % allowance for the snap error at 1e-3
    assert abs(mesh_t - mc) < 4.0 * se + 0.01 * mc


def _switching_ar1(x):
    """x' = a(x) x + h_k with a = 0.6 right of 0.1 and 0.85 left of it: the label is the
    branch taken, and the map jumps in slope across the switching point."""
    heights = np.linspace(-0.4, 0.4, 9)
    lab = (x[:, 0] > 0.1).astype(np.int64)
    a_coef = np.where(lab == 1, 0.6, 0.85)[:, None, None]
    xn = a_coef * x[:, None, :] + heights[None, :, None]
    return {"end": np.abs(xn[..., 0]) > 0.7, "next_state": xn, "label": lab,
            "next_label": (xn[..., 0] > 0.1).astype(np.int64)}


def _switching_probs():
    heights = np.linspace(-0.4, 0.4, 9)
    p = np.exp(-0.5 * (heights / 0.2) ** 2)
    return p / p.sum()


def test_labelled_mesh_snaps_within_its_label_and_matches_the_monte_carlo():
    probs = _switching_probs()
    r = 1e-3
    mesh = build_mesh(_switching_ar1, [0.0], probs, radius=r)
    lab = mesh.extra["label"]
    idx, end = mesh.index[1:], mesh.end[1:]
    live = ~end & (probs > 0)[None]
    # every successor that goes on snaps to a point of the label the map gives it, within r
    assert np.array_equal(lab[idx[live]], mesh.extra["next_label"][1:][live])
    assert np.all(mesh.snap[1:][live] <= r)
    # each point's label is the map's at that point
    assert np.array_equal(lab[1:], (mesh.points[1:, 0] > 0.1).astype(np.int64))
    t = mesh_mfpt(mesh, probs)["mfpt_from_start"]
    rng = np.random.default_rng(1)
    heights = np.linspace(-0.4, 0.4, 9)
    w = 40_000
    x, n, alive = np.zeros(w), np.zeros(w), np.ones(w, bool)
    while alive.any():
        a_coef = np.where(x > 0.1, 0.6, 0.85)
        x = np.where(alive, a_coef * x + rng.choice(heights, size=w, p=probs), x)
        n += alive
        alive &= np.abs(x) <= 0.7
    mc, se = n.mean(), n.std() / np.sqrt(w)
    assert 5.0 < mc < 500.0
    # 4 Monte Carlo standard errors plus a 1 % allowance for the snap error at 1e-3
    assert abs(t - mc) < 4.0 * se + 0.01 * mc


def test_build_mesh_refuses_bad_input():
    fn, probs = _lattice()
    for kw, field in ((dict(radius=0.0), "radius"), (dict(radius=np.nan), "radius"),
                      (dict(radius=0.4, scale=[1.0, 2.0]), "scale"),
                      (dict(radius=0.4, scale=[-1.0]), "scale"),
                      (dict(radius=0.4, max_points=0), "max_points")):
        with pytest.raises(ValueError, match=field):
            build_mesh(fn, [0.0], probs, **kw)
    with pytest.raises(ValueError, match="probs"):
        build_mesh(fn, [0.0], [0.5, -0.1, 0.6], radius=0.4)
    with pytest.raises(ValueError, match="x0"):
        build_mesh(fn, [np.nan], probs, radius=0.4)
    with pytest.raises(RuntimeError, match="max_points"):
        build_mesh(fn, [0.0], probs, radius=0.4, max_points=5)
    with pytest.raises(ValueError, match="successor_fn"):
        build_mesh(lambda x: {"end": np.zeros((1, 2), bool), "next_state": np.zeros((1, 2, 1))},
                   [0.0], probs, radius=0.4)


# --- on the model ------------------------------------------------------------------------


def _model_setup():
    from compassgait.mdp.grid import Grid
    from tests.mdp.conftest import TINY_HEIGHTS, TINY_PARAMS, tiny_actions

    grid = Grid(x1=[-0.02, 0.0, 0.02], x2=[0.34, 0.46, 0.58],
                x3=np.deg2rad([-110.0, -80.0, -50.0]), x4=np.deg2rad([-10.0, 10.0, 30.0]))
    acts = tiny_actions()
    rng = np.random.default_rng(3)
    q = rng.uniform(0.0, 1.0, (grid.n_states, int(np.shape(acts.alpha_des)[0])))
    probs = np.array([0.1, 0.2, 0.4, 0.2, 0.1])
    x0 = np.array([0.0, 0.46, np.deg2rad(-80.0), np.deg2rad(10.0)])
    return TINY_PARAMS, grid, acts, q, probs, TINY_HEIGHTS, x0


def test_policy_mesh_uses_the_closed_loops_lookup_and_end_probabilities():
    from compassgait.analysis.end_rate import SIDES, step_end_probabilities
    from compassgait.mdp.interpolation import interpolated_policy_lookup

    params, grid, acts, q, probs, heights, x0 = _model_setup()
    mesh = policy_mesh(params, grid, acts, q, x0, probs, heights, radius=0.5, block=64)
    pts = mesh.points[1:]
    assert mesh.n_points >= 1 and np.allclose(pts[0], x0)
    np.testing.assert_allclose(grid_scale(grid), [0.02, 0.12, np.deg2rad(30.0),
                                                  np.deg2rad(20.0)], rtol=1e-12)
    act = mesh.extra["action"][1:]
    want = [int(interpolated_policy_lookup(grid, jnp.asarray(q), jnp.asarray(x), "simplex")[0])
            for x in pts]
    assert act.tolist() == want
    # match_action (the default): each successor that goes on snaps to a point taking the
    # closed loop's action at the successor itself (looked up here one by one)
    live = ~mesh.end[1:] & (probs > 0)[None]
    xn = mesh.extra["next_state"][1:]
    nxt = np.array([[int(interpolated_policy_lookup(grid, jnp.asarray(q), jnp.asarray(x),
                                                    "simplex")[0]) for x in row] for row in xn])
    assert np.array_equal(mesh.extra["action"][mesh.index[1:]][live], nxt[live])
    assert np.all(mesh.snap[1:][live] <= 0.5)
    # the one-step end mass of each point is that of the closed loop's own end-probability
    # function (compassgait.analysis.end_rate, tested against the closed loop's jitted step);
    # the same compiled step: 1e-12
    e = step_end_probabilities(params, grid, acts, pts, act, probs, heights, rule="simplex")
    _, f = mesh_matrices(mesh, probs)
    np.testing.assert_allclose(f, e["end"], atol=1e-12)
    uni = np.concatenate([[0.0], np.ones(mesh.n_points)])
    sides = mesh_exit_mass(grid, mesh, probs, uni)
    for name in ("fall",) + SIDES:
        assert sides[name] == pytest.approx(float(np.mean(e[name])), abs=1e-12)
    # the summary is those functions' numbers under the QSD
    summ = mesh_summary(grid, mesh, probs)
    m = mesh_mfpt(mesh, probs)
    assert summ["points"] == mesh.n_points and summ["mfpt_qsd"] == m["mfpt"]
    assert summ["mfpt_from_start"] == m["mfpt_from_start"]
    assert summ["snap_over_move_qsd"] == mesh_snap_ratio(mesh, probs, m["qsd"])
    assert summ["end_mass_per_step_qsd"] == mesh_exit_mass(grid, mesh, probs, m["qsd"])
    assert 0.0 <= summ["snap_max"] <= 0.5


def test_policy_mesh_refuses_bad_input():
    params, grid, acts, q, probs, heights, x0 = _model_setup()
    with pytest.raises(ValueError, match="q: expected"):
        policy_mesh(params, grid, acts, q[:, :1], x0, probs, heights)
    with pytest.raises(ValueError, match="x0"):
        policy_mesh(params, grid, acts, q, x0 + np.array([1.0, 0, 0, 0]), probs, heights)
    with pytest.raises(ValueError, match="probs"):
        policy_mesh(params, grid, acts, q, x0, probs[:3], heights)
    with pytest.raises(ValueError, match="rule"):
        policy_mesh(params, grid, acts, q, x0, probs, heights, rule="cubic")
    with pytest.raises(ValueError, match="block"):
        policy_mesh(params, grid, acts, q, x0, probs, heights, block=0)
