"""Policies as files: save_policy / load_policy round trips, their use in the closed loop and
the environment without re-solving, and the refusals of a policy used elsewhere."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import compassgait as cg
from compassgait import terrain, thesis
from compassgait.control import Controller, LinearFeedback, stack_controllers
from compassgait.control.heuristic import heuristic_actions
from compassgait.mdp import Grid
from compassgait.policy import Policy, load_policy, policy_from_result, save_policy

PARAMS = cg.ModelParams(max_step_time=1.5)
HEIGHTS = np.array([0.01, 0.0, -0.01])
GRID = Grid([-0.03, 0.0, 0.03], [0.34, 0.46, 0.58, 0.7],
            np.deg2rad([-140.0, -100.0, -60.0, -20.0]), np.deg2rad([-20.0, 0.0, 20.0]))
ACTS = heuristic_actions(weights=(0.0, 1.0), step_sizes_rad=np.deg2rad([25.0, 30.0]))
PROBS = terrain.discrete([0.25, 0.5, 0.25], HEIGHTS)
X0 = thesis.state_si(thesis.WALK_START_STATE)


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    path = tmp_path_factory.mktemp("table") / "t.npz"
    table = cg.build_table(PARAMS, GRID, ACTS, HEIGHTS, path=path, progress=False)
    vi = cg.value_iteration(table, PROBS, cg.robustness_cost(table))
    return table, vi, path


def test_round_trip_and_closed_loop_without_resolving(solved, tmp_path):
    table, vi, _ = solved
    path = save_policy(tmp_path / "p.npz", vi, table, ACTS, PROBS,
                       info={"cost": "robustness", "gamma": 0.9})
    pol = load_policy(path)
    np.testing.assert_array_equal(pol.policy, vi.policy)
    np.testing.assert_array_equal(pol.values, vi.values)
    np.testing.assert_array_equal(pol.q, vi.q)
    np.testing.assert_array_equal(pol.probs, PROBS)
    assert pol.grid.to_dict() == GRID.to_dict() and pol.table_spec_hash == table.spec_hash
    assert pol.mismatch(table=table, actions=ACTS) is None
    assert pol.meta == {"cost": "robustness", "gamma": 0.9}
    for f in ("alpha_des", "impulse", "kp", "kd", "sector_bounds"):
        np.testing.assert_array_equal(getattr(pol.actions, f), getattr(ACTS, f))
    # the loaded policy walks exactly as the solved one (same keys, same lookups)
    key = jax.random.PRNGKey(1)
    a = cg.closed_loop_walks(key, PARAMS, GRID, ACTS, pol, X0, PROBS, 6, heights=HEIGHTS,
                             max_steps=5)
    b = cg.closed_loop_walks(key, PARAMS, GRID, ACTS, vi.policy, X0, PROBS, 6,
                             heights=HEIGHTS, max_steps=5)
    for f in ("steps", "fell", "left_grid", "distance", "energy"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    # an interpolated-Q policy keeps Q and its rule, and the loop uses both
    path_q = save_policy(tmp_path / "q.npz", vi, table, ACTS, PROBS, interpolation="simplex")
    pq = load_policy(path_q)
    assert pq.interpolation == "simplex"
    c = cg.closed_loop_walks(key, PARAMS, GRID, ACTS, pq, X0, PROBS, 6, heights=HEIGHTS,
                             max_steps=5)
    d = cg.closed_loop_walks(key, PARAMS, GRID, ACTS, vi.q, X0, PROBS, 6, heights=HEIGHTS,
                             max_steps=5, interpolation="simplex")
    np.testing.assert_array_equal(c.distance, d.distance)


class ScriptPD(Controller):
    """A controller defined outside the package (as in a user's script)."""

    alpha_des: jnp.ndarray
    impulse: jnp.ndarray
    gain: jnp.ndarray

    def torque(self, alpha, alpha_dot, t):
        return self.gain * (self.alpha_des - alpha)


def test_other_controller_types_round_trip(tmp_path):
    acts = stack_controllers([LinearFeedback(a, 2.0, 500.0, 50.0, bias=0.5)
                              for a in np.deg2rad([25.0, 30.0])])
    n = GRID.n_states
    pol = Policy(policy=jnp.zeros(n, jnp.int32), values=jnp.zeros(n), q=None, grid=GRID,
                 actions=acts, heights=jnp.asarray(HEIGHTS), probs=jnp.asarray(PROBS))
    back = load_policy(save_policy(tmp_path / "lf.npz", pol))
    assert type(back.actions) is LinearFeedback and back.q is None
    assert back.mismatch(actions=acts, grid=GRID) is None
    # a user's class: imported by name, or given; its recorded source hash must match
    mine = stack_controllers([ScriptPD(jnp.asarray(a), jnp.asarray(2.0), jnp.asarray(300.0))
                              for a in (0.4, 0.5)])
    path = save_policy(tmp_path / "mine.npz", Policy(
        policy=jnp.ones(n, jnp.int32), values=jnp.zeros(n), q=None, grid=GRID, actions=mine,
        heights=jnp.asarray(HEIGHTS), probs=jnp.asarray(PROBS)))
    for kw in ({}, {"controller_cls": ScriptPD}):
        back = load_policy(path, **kw)
        assert type(back.actions) is ScriptPD and back.mismatch(actions=mine) is None
    with pytest.raises(ValueError, match="controller_cls=.*LinearFeedback: the policy's "
                                         "controller type is .*ScriptPD"):
        load_policy(path, controller_cls=LinearFeedback)
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    meta = json.loads(str(data["meta"]))
    meta["controller"]["source_sha256"] = "0" * 64
    np.savez(tmp_path / "changed.npz", **{**data, "meta": json.dumps(meta)})
    with pytest.raises(ValueError, match="source changed since the policy was saved"):
        load_policy(tmp_path / "changed.npz")


def test_mismatched_policy_is_refused(solved, tmp_path):
    table, vi, _ = solved
    pol = load_policy(save_policy(tmp_path / "p.npz", vi, table, ACTS, PROBS))
    key = jax.random.PRNGKey(0)
    other_grid = Grid(GRID.axes[0], [0.34, 0.52, 0.7], GRID.axes[2], GRID.axes[3])
    with pytest.raises(ValueError, match=r"policy: does not belong here: grid axis \w+ \(3 "
                                         r"values .* vs 4 values"):
        cg.closed_loop_walks(key, PARAMS, other_grid, ACTS, pol, X0, PROBS, 2,
                             heights=HEIGHTS)
    other_acts = heuristic_actions(weights=(0.0, 1.0), step_sizes_rad=np.deg2rad([25.0, 31.0]))
    with pytest.raises(ValueError, match="action set: field alpha_des differs"):
        cg.closed_loop_walks(key, PARAMS, GRID, other_acts, pol, X0, PROBS, 2,
                             heights=HEIGHTS)
    lf = stack_controllers([LinearFeedback(a, 2.0, 500.0, 50.0) for a in [0.4] * 4])
    with pytest.raises(ValueError, match="controller type compassgait.control.feedback"):
        cg.closed_loop_walks(key, PARAMS, GRID, lf, pol, X0, PROBS, 2, heights=HEIGHTS)
    with pytest.raises(ValueError, match="interpolation 'simplex' vs the policy's 'nearest'"):
        cg.closed_loop_walks(key, PARAMS, GRID, ACTS, pol, X0, PROBS, 2, heights=HEIGHTS,
                             interpolation="simplex")
    # another table (same shape, other inputs): its spec hash differs
    fake = cg.TransitionTable(next_index=table.next_index, distance=table.distance,
                              duration=table.duration, energy=table.energy,
                              fallen=table.fallen, heights=table.heights, grid=table.grid,
                              spec_hash="0" * 64, status=table.status)
    with pytest.raises(ValueError, match="table spec_hash 000000000000 vs the policy's"):
        pol.check_matches(table=fake)
    # a table's action count must match
    with pytest.raises(ValueError, match="3 actions but the table has 4"):
        policy_from_result(vi, table, jax.tree_util.tree_map(lambda v: v[:3], ACTS), PROBS)


def test_bad_policy_files_are_refused(solved, tmp_path):
    table, vi, _ = solved
    path = save_policy(tmp_path / "p.npz", vi, table, ACTS, PROBS)
    with pytest.raises(ValueError, match="not found"):
        load_policy(tmp_path / "none.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="corrupted or not a policy file"):
        load_policy(tmp_path / "junk.npz")
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    meta = json.loads(str(data["meta"]))
    for change, match in (({"format": 99}, "format 99"),
                          ({"controller": {"type": "nowhere.mod:Thing"}}, "cannot be imported"),
                          ({"controller": {"type": "compassgait.mdp.grid:Grid"}},
                           "not a Controller class")):
        np.savez(tmp_path / "bad.npz", **{**data, "meta": json.dumps({**meta, **change})})
        with pytest.raises(ValueError, match=match):
            load_policy(tmp_path / "bad.npz")
    with pytest.raises(ValueError, match="must end in .npz"):
        save_policy(tmp_path / "p.json", vi, table, ACTS, PROBS)
    with pytest.raises(ValueError, match="needs table=, actions= and probs="):
        save_policy(tmp_path / "p2.npz", vi)
    with pytest.raises(ValueError, match="expected one policy"):
        save_policy(tmp_path / "p2.npz", jax.tree_util.tree_map(lambda v: v[None], vi), table,
                    ACTS, PROBS)


def test_env_rollout_with_a_loaded_policy(solved, tmp_path):
    from compassgait import env

    table, vi, _ = solved
    pol = load_policy(save_policy(tmp_path / "p.npz", vi, table, ACTS, PROBS))
    ep = env.EnvParams.default(model=PARAMS, grid=GRID)
    tot = env.rollout(jax.random.PRNGKey(0), ep, pol.env_policy(ep), 4)
    assert int(tot["steps"]) >= 1 and float(tot["distance"]) > 0
    with pytest.raises(ValueError, match="grid axis"):
        pol.env_policy(env.EnvParams.default(model=PARAMS))


def test_a_saved_tables_action_set_is_rebuilt_from_its_metadata(solved):
    from compassgait.mdp.table import read_metadata
    from compassgait.policy import actions_from_table_metadata

    _, _, path = solved
    acts = actions_from_table_metadata(read_metadata(path))
    assert type(acts) is type(ACTS)
    for f in ("alpha_des", "impulse", "kp", "kd", "sector_bounds"):
        np.testing.assert_array_equal(getattr(acts, f), getattr(ACTS, f))
    with pytest.raises(ValueError, match="no action set"):
        actions_from_table_metadata({"spec": {}})

