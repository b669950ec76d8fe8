"""The swing's STATES against the thesis appendix code run in GNU Octave (not only the crossing
counts, which tests/test_step.py checks).

Per the data file's ``octave_state_quirk``, rows 1-16 record the state after n - 1 updates and
the last row the state after n updates (n = crossing_updates); X3, X4 are in deg/s. Rows with
no crossing carry a placeholder X3 = 0 and are not states of the swing, so only crossing rows
are compared.
"""

import jax
import jax.numpy as jnp
import numpy as np

from compassgait import Action, ModelParams, section_state, swing, thesis
from compassgait.step import swing_init, swing_update
from tests.refdata import octave

# Same semi-implicit Euler recursion in float64 by two programs; measured agreement 1e-12
# (SI) over up to ~900 updates (rounding accumulated along the swing). 1e-10 leaves margin
# and is ~7 orders of magnitude below what one dt of timing offset would change (~1e-3).
STATE_TOL = 1e-10
OCTAVE_TO_SI = np.array([1.0, 1.0, thesis.DEG, thesis.DEG])


def _action(case):
    return Action.from_per_degree(case["alpha_des_deg"], case["impulse_Ns"], case["kp_per_deg"],
                                  case["kd_per_deg"], case["sector_bounds"])


def _section_trajectories(cases):
    """Poincaré state [C, T + 1, 4] after 0..T updates of every case's swing (one vmap)."""
    n = cases[0]["max_updates"]
    params = ModelParams(max_step_time=n * 1e-3)
    never = jnp.array([-10.0])  # no terrain event: pure integration of the swing

    def one(q0, action):
        def body(c, _):
            c = swing_update(params, action, never, c)
            return c, section_state(params, c.q)

        _, xs = jax.lax.scan(body, swing_init(params, q0, action, never), None, length=n)
        return jnp.concatenate([section_state(params, q0)[None], xs])

    q0 = jnp.array([c["post_impact_joint_state_si"] for c in cases])
    actions = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[_action(c) for c in cases])
    return np.asarray(jax.jit(jax.vmap(one))(q0, actions))


def test_swing_states_match_octave_states():
    cases = octave()["cases"]
    assert len({c["max_updates"] for c in cases}) == 1
    compared = 0
    for n_bounds in sorted({len(c["sector_bounds"]) for c in cases}):
        group = [c for c in cases if len(c["sector_bounds"]) == n_bounds]
        xs = _section_trajectories(group)
        for case, x in zip(group, xs):
            for r, row in enumerate(case["rows"]):
                if row["crossing_updates"] < 0:
                    continue
                n = row["crossing_updates"]
                after = n if r == len(case["rows"]) - 1 else n - 1  # the appendix's quirk
                assert row["octave_state_sample"] == after + 1
                ref = np.asarray(row["octave_state_X1_m_X2_m_X3_degps_X4_degps"]) * OCTAVE_TO_SI
                np.testing.assert_allclose(x[after], ref, atol=STATE_TOL, rtol=0)
                compared += 1
    assert compared == 571  # every crossing row of the file (44 of them on the last row)


def test_reported_crossing_state_matches_octave_last_row():
    # The public swing's next_state is the state AT the crossing: the appendix records exactly
    # that on its last row.
    checked = 0
    for case in octave()["cases"]:
        last = case["rows"][-1]
        if last["crossing_updates"] < 0:
            continue
        params = ModelParams(max_step_time=case["max_updates"] * 1e-3)
        out = swing(params, np.array(case["post_impact_joint_state_si"]), _action(case),
                    np.array([last["terrain_height_m"]]), track_convergence=False)
        if int(out.crossing_updates[0]) != last["crossing_updates"]:
            continue  # the hip-through-ground rows tests/test_step.py accounts for
        ref = np.asarray(last["octave_state_X1_m_X2_m_X3_degps_X4_degps"]) * OCTAVE_TO_SI
        np.testing.assert_allclose(np.asarray(out.next_state[0]), ref, atol=STATE_TOL, rtol=0)
        checked += 1
    assert checked >= 40  # 44 crossing last rows in the file
