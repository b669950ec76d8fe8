"""evaluate_policy (compassgait.evaluate) on a tiny model: the chain's MFPT against a dense solve
built by loops from the table, the chain's walks against that MFPT (Monte Carlo, 4 SE), the
closed loop's Poisson interval against its defining tail probabilities, falls and grid exits
counted apart, and bad input refused before any work."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from compassgait import terrain, thesis
from compassgait.control.heuristic import heuristic_actions
from compassgait.evaluate import (
    Chain,
    ClosedLoop,
    _poisson_mfpt,
    evaluate_policy,
)
from compassgait.mdp import Grid, build_table
from compassgait.mdp.table import OFF_GRID
from compassgait.model.params import ModelParams
from compassgait.policy import Policy

PARAMS = ModelParams(max_step_time=1.5)
HEIGHTS = np.array([0.01, 0.0, -0.01])
PROBS = np.asarray(terrain.discrete([0.25, 0.5, 0.25], HEIGHTS))
X0 = np.asarray(thesis.state_si(thesis.WALK_START_STATE))


@pytest.fixture(scope="module")
def setup():
    grid = Grid([-0.03, 0.0, 0.03], [0.34, 0.46, 0.58, 0.7],
                np.deg2rad([-140.0, -100.0, -60.0, -20.0]), np.deg2rad([-20.0, 0.0, 20.0]))
    acts = heuristic_actions(weights=(0.0, 1.0), step_sizes_rad=np.deg2rad([25.0, 30.0]))
    table = build_table(PARAMS, grid, acts, HEIGHTS, chunk_size=64, progress=False)
    pol = jnp.ones(grid.n_states, jnp.int32)
    policy = Policy(policy=pol, values=jnp.zeros(grid.n_states), q=None, grid=grid,
                    actions=acts, heights=jnp.asarray(HEIGHTS), probs=jnp.asarray(PROBS),
                    table_spec_hash=table.spec_hash)
    return table, policy


def test_chain_and_closed_loop(setup):
    table, policy = setup
    ev = evaluate_policy(jax.random.PRNGKey(0), policy,
                         [Chain(kind="tensor", n_walkers=3000, max_steps=400),
                          ClosedLoop(n_walkers=24, max_steps=60)],
                         params=PARAMS, x0=X0, table=table, target_m=np.inf)
    ch = ev["tensor"]
    # oracle: (I - Q) m = 1 on the policy chain built by loops from the table
    nxt = np.asarray(table.next_index)
    pol = np.asarray(policy.policy)
    n = table.n_states - 1
    q = np.zeros((n, n))
    for s in range(1, n + 1):
        for k, p in enumerate(PROBS):
            if nxt[s, pol[s], k]:
                q[s - 1, nxt[s, pol[s], k] - 1] += p
    m = np.linalg.solve(np.eye(n) - q, np.ones(n))
    s0 = int(table.grid.bin(X0))
    assert ch.mfpt_from_start == pytest.approx(m[s0 - 1], rel=1e-9)
    assert ch.mfpt_method == "qsd" and ch.mfpt_ci95 == (ch.mfpt_steps, ch.mfpt_steps)
    # every chain walk ended (max_steps far beyond the MFPT): its mean steps estimate m[s0]
    st = ch.stats
    steps = np.asarray(st.steps) + np.asarray(st.fell) + np.asarray(st.left_grid)
    assert ch.falls + ch.grid_exits == ch.walkers and ch.steps == steps.sum()
    assert abs(steps.mean() - m[s0 - 1]) <= 4 * steps.std() / np.sqrt(steps.size) + 1e-12
    # falls apart from exits: the table's OFF_GRID successors are exits on the chain
    status = np.asarray(table.status)[np.arange(1, n + 1), pol[1:]]
    off = status == OFF_GRID
    assert off.any() and not off.all()  # the setup has both kinds of end
    assert ch.grid_exits > 0 and ch.falls > 0
    cl = ev["closed_loop"]
    done = np.asarray(cl.stats.done)
    assert cl.falls + cl.grid_exits + int(done.sum()) <= cl.walkers
    assert cl.falls == int(np.asarray(cl.stats.fell).sum())
    assert cl.grid_exits == int(np.asarray(cl.stats.left_grid).sum())
    lo, hi = cl.mfpt_ci95
    assert lo <= cl.mfpt_steps <= hi


@pytest.mark.parametrize("ends", [0, 1, 7, 40])
def test_poisson_interval_is_the_exact_one(ends):
    steps = 1000
    mfpt, (lo, hi), method = _poisson_mfpt(steps, ends)
    if ends == 0:
        assert method == "censored_bound" and hi == np.inf
        # P(0 events | mean = steps / lo) = 2.5 %
        assert scipy.stats.poisson.pmf(0, steps / lo) == pytest.approx(0.025, rel=1e-9)
        return
    assert method == "censored_mle" and mfpt == steps / ends
    # Garwood limits on the mean count c: P(N >= ends | c_lo) = P(N <= ends | c_hi) = 2.5 %
    c_lo, c_hi = steps / hi, steps / lo
    assert scipy.stats.poisson.sf(ends - 1, c_lo) == pytest.approx(0.025, rel=1e-8)
    assert scipy.stats.poisson.cdf(ends, c_hi) == pytest.approx(0.025, rel=1e-8)


def test_bad_input_refused_before_work(setup):
    table, policy = setup
    key = jax.random.PRNGKey(0)
    with pytest.raises(ValueError, match="needs table="):
        evaluate_policy(key, policy, [Chain(kind="tensor")], params=PARAMS, x0=X0)
    with pytest.raises(ValueError, match="needs successors="):
        evaluate_policy(key, policy, [Chain(kind="interpolated")], params=PARAMS, x0=X0)
    with pytest.raises(ValueError, match="kind="):
        evaluate_policy(key, policy, [Chain(kind="bogus")], params=PARAMS, x0=X0)
    with pytest.raises(ValueError, match="end_rate"):
        evaluate_policy(key, policy, [ClosedLoop(off_grid="nearest", end_rate=True)],
                        params=PARAMS, x0=X0)
    with pytest.raises(ValueError, match="given twice"):
        evaluate_policy(key, policy, [ClosedLoop(), ClosedLoop()], params=PARAMS, x0=X0)
    with pytest.raises(ValueError, match="x0"):
        evaluate_policy(key, policy, [ClosedLoop()], params=PARAMS, x0=[0.0, np.nan, 0, 0])


def test_recorded_walks_follow_the_table_and_are_the_same_walks(setup):
    """Chain(record=True) keeps each step's successor and ClosedLoop(record=True) the walks'
    records; oracle: every recorded successor is one of the table's successors of the state
    before it under the policy's action (a chain walk is a path of the table), the records'
    active steps count the stats' steps, and the stats equal the unrecorded walks'."""
    table, policy = setup
    key = jax.random.PRNGKey(3)
    kw = {"params": PARAMS, "x0": X0, "table": table, "target_m": np.inf}
    def evs(record):
        return [Chain(kind="tensor", n_walkers=50, max_steps=40, record=record),
                ClosedLoop(n_walkers=4, max_steps=30, record=record)]

    plain = evaluate_policy(key, policy, evs(False), **kw)
    rec = evaluate_policy(key, policy, evs(True), **kw)
    for name in ("tensor", "closed_loop"):
        a, b = plain[name].stats, rec[name].stats
        for f in ("steps", "distance", "energy", "fell", "left_grid"):
            np.testing.assert_array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)))
    succ = rec["tensor"].extra["successors"]
    assert succ.shape == (50, 40)
    nxt, pol = np.asarray(table.next_index), np.asarray(policy.policy)
    st = rec["tensor"].stats
    s0 = int(table.grid.bin(X0))
    for w in range(50):
        s, seq = s0, succ[w][succ[w] >= 0]
        # one recorded successor per step taken, plus the ending step (successor 0)
        ended = bool(np.asarray(st.fell)[w] | np.asarray(st.left_grid)[w])
        assert seq.size == int(np.asarray(st.steps)[w]) + ended
        for s_next in seq:
            assert s_next in nxt[s, pol[s]]
            s = s_next
    r = rec["closed_loop"].extra["records"]
    active = np.asarray(r.active)
    cl = rec["closed_loop"].stats
    assert active.shape == (4, 30)
    # a record is active at every iteration the walker met still walking: each step taken,
    # the falling step, and the iteration that found the state off the grid
    np.testing.assert_array_equal(active.sum(axis=1), np.asarray(cl.steps)
                                  + np.asarray(cl.fell) + np.asarray(cl.left_grid))
    assert "successors" not in plain["tensor"].extra and "records" not in plain[
        "closed_loop"].extra
