"""Appendix step variants (``AppendixMechanics.variant``) against the appendix code in Octave.

Oracles (tests/data/octave_step_cases.json, see tests/data/README.md):
- ``"get_energy"``: ``StepToStepGetEnergy.energy_consumed`` of the 60 case-(a)/(b) steps (the
  walking table's energy); every other output must equal the table variant's.
- ``"goa"``: ``cases_c_GetHeuristicFitness`` (walking-section files: t_max 0.75 s, final_index-1),
  the tuner metric's per-point step speed D/T, SCT E/(3 g D), fall flag, y_converged and
  min_stance_angvel from ``StepToStepGOA`` at terrain height 0. The file has no per-step GOA
  outputs, so distance, time and energy are checked through these two ratios.
"""

import jax
import numpy as np
import pytest

from compassgait import Action, ModelParams, stack_actions, status, thesis
from compassgait.model.appendix import AppendixMechanics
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


def _ghf_cases():
    variants = load("octave_step_cases.json")["cases_c_GetHeuristicFitness"]["variants"]
    v = next(v for v in variants if v["variant"] == "walking_section")
    return [c for c in v["cases"] if c.get("ok", True)]


@pytest.mark.parametrize("case", range(2))
def test_goa_variant_reproduces_octave_tuner_steps(case):
    c = _ghf_cases()[case]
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
    out = _run(AppendixMechanics.full("goa"), xs, acts, heights, track=True)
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
