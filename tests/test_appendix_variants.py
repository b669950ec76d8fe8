"""Appendix step variants (``AppendixMechanics.variant``) against the appendix code in Octave.

Oracles (tests/data/octave_step_cases.json, see tests/data/README.md):
- ``"get_energy"``: ``StepToStepGetEnergy.energy_consumed`` of the 60 case-(a)/(b) steps (the
  walking table's energy); every other output must equal the table variant's.
- ``"goa"``: ``cases_c_GetHeuristicFitness`` (walking-section files: t_max 0.75 s, final_index-1),
  the tuner metric's per-point step speed D/T, SCT E/(3 g D), fall flag, y_converged and
  min_stance_angvel from ``StepToStepGOA`` at terrain height 0. The file has no per-step GOA
  outputs, so distance, time and energy are checked through these two ratios.
- ``"goa_ga"``: the same points run with the GA section's files (``ga_section``: t_max 2.0 s, no
  final_index-1, ``SwLCG_velocity`` without its parentheses), and ``"goa_ga_parens"`` against
  ``ga_section_parens`` (parentheses restored, a sensitivity run). Every ``cases_c`` point starts
  at X4 = 0, where the parentheses do not reach the impact; the impact's share is checked
  against a numpy transcription of ``ImpulseComputationEOM.m`` at X4 != 0 instead.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from compassgait import Action, ModelParams, stack_actions, status, thesis
from compassgait.model.appendix import (
    IMPACT_INERTIA,
    VARIANTS,
    AppendixMechanics,
    octave_initial_angles,
)
from compassgait.model.impact import impact
from compassgait.model.kinematics import joint_state_unchecked
from compassgait.step import step_unchecked
from tests.refdata import load

# Tolerances: the same arithmetic as the table step (tests/test_appendix.py: states 2.4e-11
# worst over the 60 cases, from the impact's 19x19 vs 4x4 solve). The GetEnergy energy sums
# ~750 |dE| terms, each a difference of ~1-40 J totals rounded at ~1e-14 J, so ~1e-11 J of
# rounding plus the states' 1e-11-level difference times dE/dx ~ 1e2 J: 1e-8 J leaves a margin
# and is >= 1e5 below the table variant's energy difference (asserted). GOA's ratios: speed and
# SCT are smooth in the states (1e-11) and in the 1e-3 s grid time (exact integers).
TOL_ENERGY = 1e-8
TOL_RATIO = 1e-8


def _action(inp):
    return Action.from_per_degree(inp["action"][0], inp["action"][1], inp["gain_schedule"],
                                  inp["ratio_schedule"], inp["angle_ratio_vec"])


def _run(mech, xs, acts, heights, track=False):
    params = ModelParams(mechanics=mech)
    f = jax.jit(jax.vmap(lambda x, a: step_unchecked(params, x, a, heights,
                                                     track_convergence=track)))
    return f(xs, acts)


@pytest.mark.parametrize("group", ["cases_a_walking", "cases_b_robustness"])
def test_get_energy_variant_reproduces_octave(group):
    cases = load("octave_step_cases.json")[group]
    xs = np.stack([thesis.state_si(c["inputs"]["state_in"]) for c in cases])
    acts = stack_actions([_action(c["inputs"]) for c in cases])
    heights = np.array(cases[0]["inputs"]["delta_terrain_vec"])
    ge = _run(AppendixMechanics.full("get_energy"), xs, acts, heights)
    tab = _run(AppendixMechanics.full(), xs, acts, heights)
    gap = 0.0
    for i, c in enumerate(cases):
        ref = c["StepToStepGetEnergy"]["energy_consumed"]
        np.testing.assert_allclose(ge.energy[i], ref, rtol=0, atol=TOL_ENERGY, err_msg=str(i))
        gap = max(gap, float(np.max(np.abs(np.asarray(tab.energy[i]) - ref))))
    # everything but the energy is the table step's, bit for bit
    for f in ("next_state", "fallen", "distance", "duration", "crossing_updates", "status"):
        np.testing.assert_array_equal(np.asarray(getattr(ge, f)), np.asarray(getattr(tab, f)))
    assert gap > 1e5 * TOL_ENERGY  # the tolerance discriminates the two energies


def _ghf_cases(section="walking_section"):
    variants = load("octave_step_cases.json")["cases_c_GetHeuristicFitness"]["variants"]
    v = next(v for v in variants if v["variant"] == section)
    return [c for c in v["cases"] if c.get("ok", True)]


def _ghf_inputs(c):
    """(states [n, 4], stacked actions, heights [1]) of one GetHeuristicFitness case."""
    inp = c["inputs"]
    n = inp["num_points"]
    hp = inp["heuristic_parameters"]
    imp = np.linspace(hp[0], hp[1], n)
    gs, rs = np.linspace(hp[2], hp[3], n), np.linspace(hp[4], hp[5], n)
    acts = stack_actions([
        Action.from_per_degree(inp["angle_des"], imp[q], np.array(inp["gain_schedule"]) * gs[q],
                               np.array(inp["ratio_schedule"]) * rs[q], inp["angle_ratio_vec"])
        for q in range(n)])
    xs = np.broadcast_to(thesis.state_si(inp["initial_states"]), (n, 4))
    heights = np.array([float(inp["terrain_height_vec_inside"])])
    return xs, acts, heights


def _check_ghf_case(c, variant):
    """Run a GetHeuristicFitness case's points with ``variant``; assert the Octave outputs."""
    xs, acts, heights = _ghf_inputs(c)
    out = _run(AppendixMechanics.full(variant), xs, acts, heights, track=True)
    d, t, e = (np.asarray(out.distance[:, 0]), np.asarray(out.duration[:, 0]),
               np.asarray(out.energy[:, 0]))
    np.testing.assert_array_equal(np.asarray(out.fallen[:, 0]), np.array(c["fallen_vec"], bool))
    codes = np.asarray(out.status[:, 0])
    assert set(codes.tolist()) <= {status.CROSSED, status.NOT_CONVERGED, status.TIMED_OUT}
    np.testing.assert_allclose(d / t, c["step_speed_vec"], rtol=0, atol=TOL_RATIO)
    np.testing.assert_allclose(e / (d * 3 * 9.81), c["sct_vec"], rtol=0, atol=TOL_RATIO)
    np.testing.assert_allclose(out.convergence_height[:, 0], c["y_converged_vec"], rtol=0,
                               atol=TOL_RATIO)
    np.testing.assert_allclose(-np.degrees(np.asarray(out.max_backward_rate[:, 0])),
                               c["min_stance_angvel_vec"], rtol=0, atol=1e-7)
    return out


@pytest.mark.parametrize("case", range(2))
def test_goa_variant_reproduces_octave_tuner_steps(case):
    _check_ghf_case(_ghf_cases()[case], "goa")


# The GA-section copy: the same arithmetic as "goa" over a longer window (2000 samples instead
# of 750), so the same tolerances. Measured worst cases over the 20 points: D/T 1.6e-14,
# E/(3 g D) 2.3e-13 (its energies are 6-8x the restored copy's, from the unparenthesised swing-leg
# velocity, so their rounding is larger too), y_converged 1.3e-13 m, min_stance_angvel
# 3.2e-11 deg/s; TOL_RATIO leaves >= 40x.
@pytest.mark.parametrize("case", range(2))
@pytest.mark.parametrize("section,variant", [("ga_section", "goa_ga"),
                                             ("ga_section_parens", "goa_ga_parens")])
def test_goa_ga_variant_reproduces_octave_ga_section_steps(section, variant, case):
    c = _ghf_cases(section)[case]
    walk = _ghf_cases()[case]
    assert c["label"] == walk["label"] and c["inputs"] == walk["inputs"]
    _check_ghf_case(c, variant)
    if variant == "goa_ga":
        # the tolerance discriminates: the printed copy's SCT is several times the restored
        # one's (the unparenthesised swing-leg velocity in every sample's kinetic energy)
        parens = np.array(_ghf_cases("ga_section_parens")[case]["sct_vec"])
        assert np.min(np.abs(np.array(c["sct_vec"]) - parens)) > 1e5 * TOL_RATIO
    else:
        # with the parentheses, the GA copy's SCT is the walking copy's wherever both cross
        # (same samples 1..c; the states differ by one sample, hence D and T)
        both = ~np.array(walk["fallen_vec"], bool)
        np.testing.assert_allclose(np.array(c["sct_vec"])[both],
                                   np.array(walk["sct_vec"])[both], rtol=1e-3)


@functools.cache
def _goa_family_outcomes():
    """The walking case-0 tuner points (point 0 crosses after 0.75 s) under the table, GOA and
    GA-section GOA variants, K = 1."""
    xs, acts, heights = _ghf_inputs(_ghf_cases()[0])
    return {v: _run(AppendixMechanics.full(v), xs, acts, heights, track=True)
            for v in ("table", "goa", "goa_ga", "goa_ga_parens")}


_OUT_FIELDS = ("next_state", "fallen", "distance", "duration", "energy", "crossing_updates",
               "max_backward_rate", "convergence_height", "impulse_energy", "collision_loss",
               "physical", "updates", "status")


def _changed(a, b):
    return {f for f in _OUT_FIELDS
            if not np.array_equal(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)))}


def test_goa_ga_differs_from_goa_only_where_it_claims():
    assert "goa_ga" in VARIANTS and "goa_ga_parens" not in VARIANTS  # sensitivity only
    assert ModelParams(mechanics=AppendixMechanics.full("goa_ga")).max_updates == 1999
    assert ModelParams(mechanics=AppendixMechanics.full("goa")).max_updates == 749
    o = _goa_family_outcomes()
    goa, ga, par, tab = o["goa"], o["goa_ga"], o["goa_ga_parens"], o["table"]
    dt = ModelParams().dt
    # the parentheses: only the energy (at X4 = 0 they do not reach the impact)
    assert _changed(ga, par) == {"energy"}
    # the window and final_index: not the impact, nor min_stance_angvel / y_converged (here)
    assert _changed(goa, par) == {"next_state", "fallen", "distance", "duration", "energy",
                                  "crossing_updates", "updates", "status"}
    # point 0 crosses after 749 updates: outside the 0.75 s window, inside the 2.0 s one
    cu_goa, cu_ga = np.asarray(goa.crossing_updates[:, 0]), np.asarray(ga.crossing_updates[:, 0])
    assert cu_goa[0] == -1 and 749 < cu_ga[0] < 1999
    assert int(goa.status[0, 0]) == status.TIMED_OUT and int(ga.status[0, 0]) == status.CROSSED
    both = cu_goa >= 0
    np.testing.assert_array_equal(cu_ga[both], cu_goa[both])
    # no final_index - 1: the state at the crossing sample itself (the table step's for its
    # last height), the duration one sample later than the walking copy's
    np.testing.assert_array_equal(np.asarray(ga.next_state), np.asarray(tab.next_state))
    np.testing.assert_array_equal(np.asarray(ga.duration[:, 0]), (cu_ga + 1) * dt)
    np.testing.assert_array_equal(np.asarray(goa.duration[both, 0]), cu_goa[both] * dt)
    np.testing.assert_array_equal(np.asarray(ga.distance), np.asarray(ga.next_state[..., 1]))
    # energy window 1..c in both copies: equal with the parentheses wherever both cross
    np.testing.assert_array_equal(np.asarray(par.energy[both]), np.asarray(goa.energy[both]))
    assert np.all(np.asarray(ga.energy) > 2 * np.asarray(par.energy))


def test_goa_ga_window_edges():
    # GA copy: a crossing at the window's last sample W falls (is_fallen = final_index ==
    # length(HitCheck_raw) - 1 = W) with X3 = X4 = 0; at sample W-1 it carries the final rates
    xs, acts, heights = _ghf_inputs(_ghf_cases()[0])
    xs, acts = xs[-1:], jax.tree_util.tree_map(lambda a: a[-1:], acts)
    n_hit = int(_goa_family_outcomes()["goa_ga"].crossing_updates[-1, 0])  # crossing update
    mech = AppendixMechanics(**{**{n: True for n in ("push_off_frame", "swap_rate",
                                                      "impact_inertia", "impact_units",
                                                      "octave_kinematics", "hip_check_off")},
                                "variant": "goa_ga"})
    ref = _goa_family_outcomes()["goa_ga"]
    for extra, fallen in ((0, True), (1, False)):
        params = ModelParams(mechanics=mech, max_step_time=(n_hit + extra) * 1e-3)
        assert params.max_updates == n_hit + extra
        out = jax.jit(jax.vmap(lambda x, a, p=params: step_unchecked(p, x, a, heights)))(xs, acts)
        assert bool(out.fallen[0, 0]) == fallen
        assert int(out.status[0, 0]) == (status.TIMED_OUT if fallen else status.CROSSED)
        np.testing.assert_array_equal(np.asarray(out.duration[0, 0]), (n_hit + 1) * 1e-3)
        x = np.asarray(out.next_state[0, 0])
        np.testing.assert_array_equal(x[:2], np.asarray(ref.next_state[-1, 0, :2]))
        if fallen:
            np.testing.assert_array_equal(x[2:], 0.0)
        else:  # sample W-1 holds sample W's (the final) rates
            assert np.all(x[2:] != np.asarray(ref.next_state[-1, 0, 2:]))


def _octave_impulse(params, x, impulse, parens):
    """``ImpulseComputationEOM.m`` transcribed (numpy, its 19x19 systems as printed), fed as
    ``StepToStepGOA``'s t_max = 0 run feeds it: sample 1's positions and velocities, the swing
    leg's CoM velocity as the GA section's ``BipedOneStepEOM`` prints it (``parens=False``) or
    restored. x: SI state [4]. Returns (new theta1_dot, new theta2_dot) [rad/s] after the leg
    swap (``SwitchStanceOneStepEOM``: omega3, omega2) and the push-off work KE2 - KE1 [J]."""
    L, b, m, mh = (float(params.leg_length), float(params.leg_com), float(params.leg_mass),
                   float(params.hip_mass))
    th1, th2 = (float(v) for v in octave_initial_angles(jnp.asarray(x), L))
    w1, w2 = float(x[2]), float(x[3])
    c1, s1, c12, s12 = np.cos(th1), np.sin(th1), np.cos(th1 + th2), np.sin(th1 + th2)
    r = (L - b) / L
    hip, st = L * np.array([c1, s1]), r * L * np.array([c1, s1])
    foot, sw = hip + L * np.array([c12, s12]), hip + b * np.array([c12, s12])
    v_hip = L * w1 * np.array([-s1, c1])
    v_st = r * v_hip
    if parens:
        v_sw = v_hip + b * (w1 + w2) * np.array([-s12, c12])
    else:  # (-SwLCG_ratio*L*sin(theta1+theta2).*theta_dot1 + theta_dot2), same for cos
        v_sw = v_hip + np.array([-b * s12 * w1 + w2, b * c12 * w1 + w2])
    ic = np.array([-x[1], x[0]])  # IC_StLeg_position
    r2a, r2b, r3a, r3b = st - ic, st - hip, sw - foot, sw - hip
    m1, m2, m3 = mh, m, m
    j = IMPACT_INERTIA
    d = np.pi / 180

    def system(strike):
        a = np.zeros((20, 20))  # 1-based like the listing
        for i, mi in ((1, m1), (2, m1)):
            a[i, i], a[i, 9 + i] = 1, 1 / mi
        a[3, 3] = 1  # r1 = 0
        a[4, 4], a[4, 12], a[4, 14] = 1, 1 / m2, 1 / m2
        a[5, 5], a[5, 13], a[5, 15] = 1, 1 / m2, 1 / m2
        a[6, 6], a[6, 12], a[6, 13], a[6, 14], a[6, 15] = (1, r2a[1] / j, -r2a[0] / j,
                                                           r2b[1] / j, -r2b[0] / j)
        a[7, 7], a[7, 16], a[7, 18] = 1, 1 / m3, 1 / m3
        a[8, 8], a[8, 17], a[8, 19] = 1, 1 / m3, 1 / m3
        a[9, 9], a[9, 16], a[9, 17], a[9, 18], a[9, 19] = (1, r3a[1] / j, -r3a[0] / j,
                                                           r3b[1] / j, -r3b[0] / j)
        a[10, 10], a[10, 14], a[10, 18] = 1, 1, 1
        a[11, 11], a[11, 15], a[11, 19] = 1, 1, 1
        a[12, 12], a[13, 13] = 1, 1
        if strike:
            a[14, 7], a[14, 9], a[15, 8], a[15, 9] = 1, r3a[1], 1, -r3a[0]
        else:
            a[14, 16], a[15, 17] = 1, 1
        a[16, 1], a[16, 4], a[16, 6] = -1, 1, r2b[1]
        a[17, 2], a[17, 5], a[17, 6] = -1, 1, -r2b[0]
        a[18, 1], a[18, 7], a[18, 9] = -1, 1, r3b[1]
        a[19, 2], a[19, 8], a[19, 9] = -1, 1, -r3b[0]
        return a[1:, 1:]

    def ke(v):  # EnergyComputation: sum 0.5 m |v|^2 + 0.5 J omega^2, omegas as passed
        return (0.5 * m1 * (v[0]**2 + v[1]**2) + 0.5 * j * v[2]**2
                + 0.5 * m2 * (v[3]**2 + v[4]**2) + 0.5 * j * v[5]**2
                + 0.5 * m3 * (v[6]**2 + v[7]**2) + 0.5 * j * v[8]**2)

    # omega2_pre = Base_angvel (deg/s) * pi/180; omega3_pre = SwLeg_angvel (rad/s) * pi/180
    pre = np.array([*v_hip, 0.0, *v_st, w1, *v_sw, (w1 + w2) * d])
    rhs = np.zeros(19)
    rhs[:9] = pre
    arm = r2a - r2b
    rhs[11:13] = -impulse * arm / np.hypot(*arm)
    x1 = np.linalg.solve(system(False), rhs)
    rhs = np.zeros(19)
    rhs[:9] = x1[:9]
    rhs[[2, 5, 8]] *= d  # omega*_pre*pi/180 again, on rates already in rad/s
    x2 = np.linalg.solve(system(True), rhs)
    return x2[8], x2[5], ke(x1[:9]) - ke(pre)


# Tolerance: the table step's impact matches the Octave 19x19 solve to 2e-12 (post-impact state,
# tests/test_appendix.py); against this transcription (numpy's LU of the same 19x19 systems,
# condition ~1e5) the measured worst is 2.2e-13 rad/s and 4e-15 J. 1e-9 leaves a margin, and
# the unparenthesised swing-leg velocity moves the post-impact rates by 4e-2 to 1.1e-1 rad/s at
# |X4| = 10-15 deg/s (asserted > 1e-2): the GA copy's impact differs wherever X4 != 0.
TOL_IMPACT = 1e-9


@pytest.mark.parametrize("x4_degps", [0.0, 10.0, -15.0])
def test_goa_ga_impact_against_the_appendix_impulse_system(x4_degps):
    x = thesis.state_si([0.0, 0.46, -70.0, x4_degps])
    impulse = 3.0
    got = {}
    for variant, parens in (("goa_ga", False), ("goa_ga_parens", True)):
        params = ModelParams(mechanics=AppendixMechanics.full(variant))
        q, _ = joint_state_unchecked(params, jnp.asarray(x))
        imp = impact(params, q, impulse)
        w_st, w_int, work = _octave_impulse(params, x, impulse, parens)
        np.testing.assert_allclose(np.asarray(imp.q_post[2:]), [w_st, w_int], rtol=0,
                                   atol=TOL_IMPACT)
        np.testing.assert_allclose(float(imp.impulse_energy), work, rtol=0, atol=TOL_IMPACT)
        got[variant] = imp
    # the parentheses do not touch "goa"'s impact; the printed ones move it in proportion to X4
    params = ModelParams(mechanics=AppendixMechanics.full("goa"))
    q, _ = joint_state_unchecked(params, jnp.asarray(x))
    np.testing.assert_array_equal(np.asarray(impact(params, q, impulse).q_post),
                                  np.asarray(got["goa_ga_parens"].q_post))
    gap = np.max(np.abs(np.asarray(got["goa_ga"].q_post - got["goa_ga_parens"].q_post)))
    if x4_degps == 0.0:
        assert gap == 0.0
    else:
        assert gap > 1e-2
