"""A controller written by a user, outside the library, as the docs describe it: the thesis's
PD with one sector. It must give the same step outcomes as the library's Action, build a
table and walk in the closed loop, with no library edit. Only public names are used."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import compassgait as cg
from compassgait import terrain, thesis
from compassgait.control import Controller, stack_controllers
from compassgait.mdp import Grid


class MyPD(Controller):
    """tau = kp (alpha_des - alpha) - kd alpha_dot: one sector, gains in SI."""

    alpha_des: jnp.ndarray
    impulse: jnp.ndarray
    kp: jnp.ndarray
    kd: jnp.ndarray

    def torque(self, alpha, alpha_dot, t):
        return self.kp * (self.alpha_des - alpha) - self.kd * alpha_dot


PARAMS = cg.ModelParams(max_step_time=1.5)
HEIGHTS = np.array([0.01, 0.0, -0.01])
# chapter 5's PD: KP 10 N·m/deg, KD 1 N·m·s/deg, P 2 N·s
KP, KD, P = 10.0 / thesis.DEG, 1.0 / thesis.DEG, 2.0
ALPHAS = np.deg2rad([25.0, 30.0])
# The two controllers evaluate the same float64 expression (the Action's one-sector schedule
# selects kp[0], kd[0] with no bound); XLA may fuse the two programs differently, so allow
# last-bit differences, amplified by the ~700 integration updates of a swing: 1e-12.
TOL = 1e-12


def mine(alpha):
    return MyPD(alpha_des=jnp.asarray(alpha), impulse=jnp.asarray(P), kp=jnp.asarray(KP),
                kd=jnp.asarray(KD))


def theirs(alpha):
    return cg.Action(alpha, P, kp=[KP], kd=[KD], sector_bounds=[])


def test_user_pd_gives_the_same_step_outcomes_as_action():
    x = thesis.state_si(thesis.WALK_START_STATE)
    h = np.asarray(thesis.TERRAIN_HEIGHTS_M)
    for alpha in ALPHAS:
        a, b = cg.step(PARAMS, x, mine(alpha), h), cg.step(PARAMS, x, theirs(alpha), h)
        np.testing.assert_array_equal(a.status, b.status)
        assert (np.asarray(a.status) == 0).any()  # some heights are crossed
        for f in ("next_state", "distance", "duration", "energy", "convergence_height"):
            np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=TOL, atol=TOL,
                                       err_msg=f)


def test_user_pd_jits_and_vmaps_like_action():
    xs = jnp.asarray(Grid.strided(8).states()[:6])
    mine_set, their_set = (stack_controllers([f(a) for a in ALPHAS]) for f in (mine, theirs))
    pick = jnp.array([0, 1, 0, 1, 1, 0])
    run = jax.jit(jax.vmap(lambda x, i, acts: cg.step_unchecked(
        PARAMS, x, jax.tree_util.tree_map(lambda v: v[i], acts), HEIGHTS),
        in_axes=(0, 0, None)))
    a, b = run(xs, pick, mine_set), run(xs, pick, their_set)
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_allclose(a.next_state, b.next_state, rtol=TOL, atol=TOL)
    # the pooled batch evaluator takes the user's stacked set too
    c = cg.step_batch(PARAMS, xs, jax.tree_util.tree_map(lambda v: v[pick], mine_set),
                      HEIGHTS)
    np.testing.assert_array_equal(c.status, b.status)
    np.testing.assert_allclose(c.next_state, b.next_state, rtol=TOL, atol=TOL)


def test_user_pd_builds_a_table_and_walks_in_the_closed_loop(tmp_path):
    grid = Grid([-0.03, 0.0, 0.03], [0.34, 0.46, 0.58, 0.7],
                np.deg2rad([-140.0, -100.0, -60.0, -20.0]), np.deg2rad([-20.0, 0.0, 20.0]))
    mine_set = stack_controllers([mine(a) for a in ALPHAS])
    their_set = stack_controllers([theirs(a) for a in ALPHAS])
    t_mine = cg.build_table(PARAMS, grid, mine_set, HEIGHTS, path=tmp_path / "mine.npz",
                            progress=False)
    t_theirs = cg.build_table(PARAMS, grid, their_set, HEIGHTS, progress=False)
    np.testing.assert_array_equal(t_mine.next_index, t_theirs.next_index)
    np.testing.assert_array_equal(t_mine.status, t_theirs.status)
    np.testing.assert_allclose(t_mine.distance, t_theirs.distance, rtol=TOL, atol=TOL)
    # the controller type is in the spec: the same numbers under another type never share a
    # cache entry
    assert t_mine.spec_hash != t_theirs.spec_hash
    assert cg.load_table(tmp_path / "mine.npz").spec_hash == t_mine.spec_hash

    probs = terrain.discrete([0.25, 0.5, 0.25], HEIGHTS)
    vi = cg.value_iteration(t_mine, probs, cg.robustness_cost(t_mine))
    x0 = thesis.state_si(thesis.WALK_START_STATE)
    key = jax.random.PRNGKey(3)
    st = cg.closed_loop_walks(key, PARAMS, grid, mine_set, vi.policy, x0, probs, 8,
                              heights=HEIGHTS, max_steps=6, off_grid="nearest")
    ref = cg.closed_loop_walks(key, PARAMS, grid, their_set, vi.policy, x0, probs, 8,
                               heights=HEIGHTS, max_steps=6, off_grid="nearest")
    assert int(np.sum(st.steps)) > 8  # the walkers walk (more than one step each on average)
    np.testing.assert_array_equal(st.steps, ref.steps)
    np.testing.assert_array_equal(st.fell, ref.fell)
    # a few steps amplify last-bit differences far less than 1e-9 m
    np.testing.assert_allclose(st.distance, ref.distance, rtol=1e-9, atol=1e-9)


def test_a_changed_user_controller_gets_a_new_table_spec():
    # two classes with the same fields but different torque code: the spec records each
    # class's source, so cached tables of one are never reused for the other
    class Doubled(MyPD):
        def torque(self, alpha, alpha_dot, t):
            return 2.0 * super().torque(alpha, alpha_dot, t)

    grid = Grid.strided(8)
    from compassgait.mdp.table import spec_hash, table_spec

    s1 = spec_hash(table_spec(PARAMS, grid, stack_controllers([mine(ALPHAS[0])]), HEIGHTS))
    d = Doubled(**{f: getattr(mine(ALPHAS[0]), f) for f in ("alpha_des", "impulse", "kp",
                                                            "kd")})
    s2 = spec_hash(table_spec(PARAMS, grid, stack_controllers([d]), HEIGHTS))
    assert s1 != s2
    assert isinstance(d, eqx.Module)
