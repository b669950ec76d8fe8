"""Appendix-compatibility mechanics against the appendix code run in GNU Octave.

Oracle: tests/data/octave_step_cases.json (the thesis appendix's StepToStepTFarchive.m, defects
included, run in Octave 7.3; see tests/data/README.md). Nothing here compares the code with
itself except the switch-isolation tests, which compare two mechanics of this code.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from compassgait import Action, ModelParams, stack_actions, status, step, thesis
from compassgait.batch import step_batch
from compassgait.model.appendix import AppendixMechanics, monte_carlo_probs, switch_names
from compassgait.model.impact import impact
from compassgait.model.kinematics import joint_state_unchecked
from compassgait.step import step_unchecked
from tests.refdata import load

# Tolerances. The appendix solves its impact as a 19x19 system with 1e-4 kg m^2 inertias
# (condition number ~1e5) where we solve the equivalent reduced 4x4 one; our swing uses a
# polynomial sincos (<= 2 ulp) and SI gains where Octave uses libm and degrees. Those are
# 1e-16-relative differences, amplified ~1e5 by the impact's conditioning and up to ~1e2 over a
# swing's ~10^3 updates: measured worst cases over the 60 cases are 2e-12 (post-impact state),
# 2.4e-11 (states out), 4e-12 m (distance), 1e-14 J (energy). The bounds below leave a margin of
# ~40x, and stay >= 1e5 below the effect of any single defect on the states (asserted below).
# Integers (fall flags, hit samples) and times (dt * integer) must match exactly.
TOL_POST = 1e-10
TOL_STATE = 1e-9
TOL_ENERGY = 1e-12


def _cases(group):
    return load("octave_step_cases.json")[group]


def _action(inp):
    return Action.from_per_degree(inp["action"][0], inp["action"][1], inp["gain_schedule"],
                                  inp["ratio_schedule"], inp["angle_ratio_vec"])


def _octave_post(ic):
    """IC_post_switch (deg) -> the joint state the appendix's swing starts from (SI)."""
    b, s = ic["IC_Base_angle"], ic["IC_SwLeg_angle"]
    return np.array([b * np.pi / 180 + np.pi / 2, np.pi - s * np.pi / 180 - b * np.pi / 180,
                     ic["IC_StLeg_angvel"] * np.pi / 180, ic["IC_SwLeg_angvel"] * np.pi / 180])


@functools.cache
def _run_group(group, pooled=True):
    """All cases of a group in one call: the pool (step_batch) or a jitted vmap of the core."""
    params = ModelParams(mechanics="appendix")
    cases = _cases(group)
    xs = np.stack([thesis.state_si(c["inputs"]["state_in"]) for c in cases])
    acts = stack_actions([_action(c["inputs"]) for c in cases])
    heights = np.array(cases[0]["inputs"]["delta_terrain_vec"])
    for c in cases:
        np.testing.assert_array_equal(c["inputs"]["delta_terrain_vec"], heights)
    if pooled:
        out = step_batch(params, xs, acts, heights, pool=16, refill_every=64)
    else:
        out = jax.jit(jax.vmap(lambda x, a: step_unchecked(params, x, a, heights,
                                                           track_convergence=False)))(xs, acts)
    return cases, xs, acts, out


@jax.jit
def _impacts(xs, impulses):
    """(appendix impact, text post-impact state) of every case (one compiled program)."""
    def one(x, p):
        app = ModelParams(mechanics="appendix")
        q_pre, _ = joint_state_unchecked(app, x)
        q_text, _ = joint_state_unchecked(ModelParams(), x)
        return impact(app, q_pre, p), impact(ModelParams(), q_text, p).q_post
    return jax.vmap(one)(xs, impulses)


@pytest.mark.parametrize("group,pooled", [("cases_a_walking", False),
                                          ("cases_b_robustness", True)])
def test_appendix_step_reproduces_octave(group, pooled):
    cases, xs, acts, out = _run_group(group, pooled)
    imps, text_posts = _impacts(jnp.asarray(xs), acts.impulse)
    text_miss = 0.0
    for i, c in enumerate(cases):
        ref = c["StepToStepTFarchive"]
        fallen = np.array(ref["is_fallen"], bool)
        np.testing.assert_array_equal(np.asarray(out.fallen[i]), fallen, err_msg=f"case {i}")
        states = np.array(ref["states_out"], float)
        states[:, 2:] *= np.pi / 180  # deg/s -> rad/s
        np.testing.assert_allclose(out.next_state[i], states, rtol=0, atol=TOL_STATE)
        np.testing.assert_allclose(out.distance[i], ref["distance_traversed"], rtol=0,
                                   atol=TOL_STATE)
        times = np.broadcast_to(np.asarray(ref["time_elapsed"], float), fallen.shape)
        np.testing.assert_array_equal(out.duration[i], times)  # dt * integer: exact
        np.testing.assert_allclose(out.energy[i], ref["energy_consumed"], rtol=0,
                                   atol=TOL_ENERGY)
        # hit samples: HitList = crossing updates (+1 for the last row), num_max where fallen
        cu = np.asarray(out.crossing_updates[i])
        last = np.arange(cu.size) == cu.size - 1
        np.testing.assert_array_equal(np.where(cu < 0, ref["num_max"], cu + last),
                                      ref["HitList"])
        # the impact alone, from the same joint state: KE differences and the swing's start
        imp = jax.tree_util.tree_map(lambda a, i=i: a[i], imps)
        np.testing.assert_allclose(imp.q_post, _octave_post(ref["IC_post_switch"]), rtol=0,
                                   atol=TOL_POST)
        ke = ref["KE_vec"]
        np.testing.assert_allclose(imp.impulse_energy, ke[1] - ke[0], rtol=0, atol=TOL_ENERGY)
        np.testing.assert_allclose(imp.collision_loss, ke[1] - ke[2], rtol=0, atol=TOL_ENERGY)
        text_miss = max(text_miss, float(np.max(np.abs(text_posts[i] - imp.q_post))))
    # the tolerance discriminates: the text mechanics miss the appendix's post-impact state
    # by far more than TOL_POST
    assert text_miss > 1e5 * TOL_POST


def test_checked_step_equals_pool_in_appendix_mode():
    params = ModelParams(mechanics="appendix")
    cases, xs, acts, out = _run_group("cases_b_robustness", True)
    heights = np.array(cases[0]["inputs"]["delta_terrain_vec"])
    for i in (0, 5):
        one = step(params, xs[i], jax.tree_util.tree_map(lambda a, i=i: a[i], acts), heights)
        # same arithmetic, different XLA programs (fusion): see tests/test_step.py FUSION_TOL
        np.testing.assert_allclose(one.next_state, out.next_state[i], rtol=0, atol=1e-10)
        np.testing.assert_array_equal(one.fallen, out.fallen[i])
        np.testing.assert_array_equal(one.crossing_updates, out.crossing_updates[i])


def test_mechanics_spellings():
    assert ModelParams(mechanics=AppendixMechanics()) == ModelParams()
    assert ModelParams(mechanics="appendix").mechanics == AppendixMechanics.full()
    assert ModelParams(mechanics="appendix").max_updates == 1499
    with pytest.raises(ValueError, match="mechanics"):
        ModelParams(mechanics="octave")
    with pytest.raises(ValueError, match="unknown switch"):
        AppendixMechanics.only("nope")
    with pytest.raises(ValueError, match="bool"):
        AppendixMechanics(swap_rate=1)


_OUT_FIELDS = ("next_state", "fallen", "distance", "duration", "energy", "crossing_updates",
               "max_backward_rate", "impulse_energy", "collision_loss", "physical", "updates",
               "status")

# What each switch may change (everything else must stay bit-identical to the text step).
# Impact switches change the post-impact state and so everything after it.
_DOWNSTREAM = set(_OUT_FIELDS) - {"physical"}
_MAY_CHANGE = {
    "push_off_frame": _DOWNSTREAM,
    "swap_rate": _DOWNSTREAM - {"impulse_energy", "collision_loss"},
    "impact_inertia": _DOWNSTREAM,
    "impact_units": set(),  # no effect without impact_inertia
    "octave_kinematics": _DOWNSTREAM,
    "time_limit": set(),  # these swings all end before 1.499 s
    "hip_check_off": set(),  # no hip comes down in these steps
    # integrates the whole window; rows crossed again later become RECROSSED falls (checked
    # separately below: the other rows stay identical)
    "recross_falls": {"updates", "next_state", "fallen", "distance", "duration", "energy",
                      "crossing_updates", "status"},
    "output_sample_early": {"next_state", "distance", "duration"},
    "fallen_states": set(),  # nothing falls here
    "distance_row": {"distance"},
    "energy_window": {"energy"},
    "outcome_checks_off": set(),  # all steps here are physical
}


def _switch_setup():
    # walking steps from the Table 6.1 state at the thesis heights: every height crosses
    # well within 1.5 s under the text mechanics
    x = thesis.state_si(thesis.TABLE_6_1["state"])
    xs = np.stack([x, x + np.array([0.0, 0.02, -0.05, 0.0])])
    acts = stack_actions([Action.ramped(27.5 * thesis.DEG, 3.558, 1.366, 1.08),
                          Action.ramped(27.5 * thesis.DEG, 3.2, 1.2, 1.0)])
    return xs, acts, np.asarray(thesis.TERRAIN_HEIGHTS_M)


def _outcome(params, xs, acts, heights):
    f = jax.jit(jax.vmap(lambda x, a: step_unchecked(params, x, a, heights,
                                                     track_convergence=False)))
    return f(xs, acts)


@functools.cache
def _text_outcome():
    xs, acts, heights = _switch_setup()
    return _outcome(ModelParams(), xs, acts, heights)


def test_switch_table_covers_every_switch():
    assert set(_MAY_CHANGE) == set(switch_names())
    text = _text_outcome()
    assert np.all(np.asarray(text.status) == status.CROSSED)
    assert int(np.max(text.updates)) < 1499


@pytest.mark.parametrize("name", switch_names())
def test_each_switch_changes_only_what_it_claims(name):
    xs, acts, heights = _switch_setup()
    text = _text_outcome()
    out = _outcome(ModelParams(mechanics=AppendixMechanics.only(name)), xs, acts, heights)
    changed = {f for f in _OUT_FIELDS
               if not np.array_equal(np.asarray(getattr(out, f)), np.asarray(getattr(text, f)))}
    assert changed <= _MAY_CHANGE[name], (name, changed)
    if _MAY_CHANGE[name]:
        assert changed, f"{name} changed nothing"
    if name == "recross_falls":
        # the first step's swing foot comes back down through every height within 1.5 s
        again = np.asarray(out.status) == status.RECROSSED
        assert again.any()
        for f in ("next_state", "distance", "duration", "energy", "crossing_updates"):
            np.testing.assert_array_equal(np.asarray(getattr(out, f))[~again],
                                          np.asarray(getattr(text, f))[~again])
        np.testing.assert_array_equal(np.asarray(out.next_state)[again], 0.0)


def test_impact_switches_touch_only_their_part():
    params = ModelParams()
    xs, acts, _ = _switch_setup()
    q, _ = joint_state_unchecked(params, jnp.asarray(xs[0]))
    base = impact(params, q, acts.impulse[0])
    swap = impact(ModelParams(mechanics=AppendixMechanics(swap_rate=True)), q, acts.impulse[0])
    np.testing.assert_array_equal(swap.q_post[:3], base.q_post[:3])
    np.testing.assert_array_equal(swap.impulse_energy, base.impulse_energy)
    # the appendix's new interleg rate is the old stance leg's absolute rate after the strike
    np.testing.assert_array_equal(swap.q_post[3], base.q_post_strike_rates[2])
    octave = AppendixMechanics(octave_kinematics=True)
    q_o, _ = joint_state_unchecked(ModelParams(mechanics=octave), jnp.asarray(xs[0]))
    np.testing.assert_allclose(q_o, q, rtol=0, atol=1e-13)  # arithmetic only
    # push-off frame: the appendix's 54.7 deg instead of the 76.7 deg leg at X2 = 0.46 (§6)
    x = thesis.state_si([0.0, 0.46, -70.0, 0.0])
    q46, _ = joint_state_unchecked(params, jnp.asarray(x))
    hip = np.array([np.cos(q46[0]), np.sin(q46[0])])
    np.testing.assert_allclose(np.degrees(np.arctan2(hip[1], hip[0])), 76.7, atol=0.05)
    point = np.array([-0.46, 0.0])
    arm = hip - point
    np.testing.assert_allclose(np.degrees(np.arctan2(arm[1], arm[0])), 54.7, atol=0.05)
    pushed = impact(ModelParams(mechanics=AppendixMechanics(push_off_frame=True)), q46, 2.0)
    plain = impact(params, q46, 2.0)
    assert float(pushed.impulse_energy) != float(plain.impulse_energy)


def test_full_has_every_switch():
    full = AppendixMechanics.full()
    assert all(getattr(full, f.name) for f in dataclasses.fields(full))
    assert not AppendixMechanics().any and full.any


def test_terrain_probabilities_against_the_appendix_monte_carlo():
    # cases_d: ComputeProbDistribution (1e6 Monte Carlo samples, rounded to 1e-4) in Octave,
    # with the exact binned Gaussian the file's authors computed beside it.
    from compassgait.terrain import gaussian_probs

    n = 1_000_000
    cases = [c for c in load("octave_step_cases.json")["cases_d_ComputeProbDistribution"]
             if "bin_vector" in c]  # the last entry is a note on the appendix's driver
    assert len(cases) == 2
    for i, c in enumerate(cases):
        h, sigma = np.array(c["bin_vector"]), c["terrain_sigma"]
        exact = np.array(c["exact_gaussian_unrounded"])
        # our exact binning (no cutoff) is the same Gaussian: float64 CDF differences
        np.testing.assert_allclose(gaussian_probs(sigma, h, 0.0, 0.0), exact, rtol=0,
                                   atol=1e-12)
        # each Monte Carlo bin: binomial, 5 standard deviations, plus <= 0.5e-4 from rounding
        # to 1e-4 and ~1e-4 from renormalising the rounded vector
        bound = 5 * np.sqrt(exact * (1 - exact) / n) + 1.5e-4
        octave_mc = np.array(c["prob_distribution"])
        assert np.all(np.abs(octave_mc - exact) <= bound), i
        ours = np.asarray(monte_carlo_probs(jax.random.PRNGKey(i), sigma, h, n))
        assert np.all(np.abs(ours - exact) <= bound), i
        np.testing.assert_allclose(ours.sum(), 1.0, rtol=0, atol=1e-12)
        # rounding to 1e-4 zeroes the outer bins exactly as in the appendix
        np.testing.assert_array_equal(ours == 0, octave_mc == 0)
