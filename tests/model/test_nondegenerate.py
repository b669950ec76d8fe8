"""Dynamics, heel strike and the passive gait at non-degenerate masses and CoM positions.

Every Drake record in tests/data has leg mass = hip mass and the leg CoM at L/2, so a swap of
``leg_mass``/``hip_mass`` or of b/(L - b) would pass the record tests. Here the oracle is
Drake's closed-form model rebuilt from the formulas quoted in the data file
(``tests/oracles.py``), evaluated at parameters where every such swap changes the answer.
"""

import numpy as np
import pytest

from compassgait import Action, ModelParams, dynamics, impact, section_state, step
from tests.oracles import drake_accel, drake_reset
from tests.refdata import angle_diff, drake, drake_to_thesis

# (leg_mass, hip_mass, leg_com from the hip) with L = 1: mass ratios 0.5, 0.14 and 3, CoM on
# either side of L/2, so m <-> mh and b <-> L - b swaps all change the dynamics.
NONDEGENERATE = [(5.0, 10.0, 0.3), (1.0, 7.0, 0.8), (3.0, 1.0, 0.2)]
# Two float64 evaluations of the same closed-form 2x2 model with O(10) entries: rounding
# level (measured <= 6e-14 on these parameters); 1e-10 leaves margin but would catch any
# swapped parameter (those change the accelerations at O(1)).
ROUNDING_TOL = 1e-10


def _states(seed, n, slope):
    rng = np.random.default_rng(seed)
    st = rng.uniform(-0.6, 0.6, n)
    sw = rng.uniform(-0.6, 0.6, n)
    rates = rng.uniform(-3.0, 3.0, (n, 2))
    return np.column_stack([st + slope, sw + slope, rates])


@pytest.mark.parametrize("m,mh,b", NONDEGENERATE)
@pytest.mark.parametrize("slope", [0.0, 0.05])
def test_dynamics_match_drake_closed_form(m, mh, b, slope):
    params = ModelParams(leg_mass=m, hip_mass=mh, leg_com=b, slope=slope)
    for i, x in enumerate(_states(1, 8, slope)):
        u = [0.0, 3.0, -7.5, 1.0, 0.0, -2.0, 12.0, 0.5][i]
        dd = drake_accel(m, mh, 1.0, b, 9.81, x, u)
        ref = np.array([-dd[0], dd[0] - dd[1]])  # theta1_ddot = -st_ddot, theta2 = st - sw
        got = np.asarray(dynamics(params, drake_to_thesis(x, slope), -u))  # tau = -u
        np.testing.assert_allclose(got, ref, atol=ROUNDING_TOL, rtol=0)


@pytest.mark.parametrize("m,mh,b", NONDEGENERATE)
def test_heel_strike_matches_drake_closed_form(m, mh, b):
    params = ModelParams(leg_mass=m, hip_mass=mh, leg_com=b)
    rng = np.random.default_rng(2)
    for _ in range(6):
        alpha = rng.uniform(0.1, 0.35)
        x_pre = np.array([alpha, -alpha, rng.uniform(0.5, 2.0), rng.uniform(-1.0, 3.0)])
        ref = drake_to_thesis(drake_reset(m, mh, 1.0, b, x_pre))
        got = np.asarray(impact(params, drake_to_thesis(x_pre), 0.0).q_post)
        assert np.all(angle_diff(got[:2], ref[:2]) < ROUNDING_TOL)
        np.testing.assert_allclose(got[2:], ref[2:], atol=ROUNDING_TOL, rtol=0)


def _drake_default_cycle_error(steps=15):
    """Walk passively from Drake's default-parameter (m 5, mh 10) limit cycle, RK4 dt = 1e-4."""
    lc = drake()["passive_walking"]["drake_default_params"]
    p = lc["params"]
    params = ModelParams(leg_mass=p["mass_leg"], hip_mass=p["mass_hip"],
                         leg_length=p["length_leg"], leg_com=p["center_of_mass_leg"],
                         gravity=p["gravity"], slope=p["slope"], integrator="rk4", dt=1e-4,
                         max_step_time=2.0)
    x_ref = np.asarray(section_state(params, drake_to_thesis(lc["limit_cycle"]["pre_impact_state"],
                                                             p["slope"])))
    passive = Action(alpha_des=0.3, impulse=0.0, kp=[0.0], kd=[0.0], sector_bounds=[])
    x, durations = x_ref, []
    for _ in range(steps):
        out = step(params, x, passive, np.array([0.0]), track_convergence=False)
        assert not bool(out.fallen[0])
        x = np.asarray(out.next_state[0])
        durations.append(float(out.duration[0]))
    return np.abs(x - x_ref), durations[-1], lc["limit_cycle"]


def test_passive_walker_settles_on_drakes_default_limit_cycle():
    err, period, lc = _drake_default_cycle_error()
    # The reported state is the first sample at/below the ramp, up to one dt = 1e-4 s after
    # the true impact; near impact X4 changes at ~100 rad/s^2 and X2, X3 at ~1-10 per s, so
    # one sample shifts X4 by up to ~1e-2 and X2, X3 by up to ~1e-3 (the same quantisation
    # bound as the project-mass cycle in tests/test_step.py). Measured after 30 steps:
    # |dX| = (3.6e-5, 7.2e-4, 1.3e-3, 5.4e-3); Floquet multipliers <= 0.58, so 15 steps from
    # the reference point already sit on our discrete cycle.
    assert np.all(err < [2e-4, 2e-3, 3e-3, 1.5e-2])
    # period: one sample (1e-4 s) of quantisation plus the state offset; 2e-3 s is generous
    # against a 0.734 s period while a wrong mass ratio moves it by ~0.05 s.
    assert abs(period - lc["step_period_s"]) < 2e-3
