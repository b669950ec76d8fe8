"""Appendix-compatibility mechanics: the thesis appendix code's step, defect by defect.

The project's default ("text") mechanics follow the thesis's text. The thesis's numbers came
from its appendix MATLAB code, which differs from the text in places (digest §6, issue 12).
``ModelParams(mechanics="appendix")`` reproduces the appendix's table step
(``StepToStepTFarchive.m`` as run in GNU Octave, ``shared/refdata/octave_step_cases.json``);
``ModelParams(mechanics=AppendixMechanics(swap_rate=True))`` switches on one difference at a
time. Every switch is a static bool (``True`` = behave like the appendix); all ``False`` is the
text-faithful step, bit for bit. The switches act inside the ordinary machinery
(``joint_state_unchecked`` -> ``impact`` -> ``swing_init/update/finalize``), so ``step``,
``step_batch``, tables, the GA and the tuner run in appendix mode unchanged.

Switches (effect when ``True``):

- ``push_off_frame``: the push-off impulse acts at the point (-X2, X1) of the stance-leg body
  (the trailing foot's position in the *leading*-foot frame, used in the trailing-foot frame),
  along the line from that point to the hip: 54.7 deg instead of the 76.7 deg leg at X2 = 0.46,
  and with a lever arm about the stance leg.
- ``swap_rate``: after the leg swap the new interleg rate theta2_dot is the old stance leg's
  absolute rate (instead of omega_old_stance - omega_old_swing).
- ``impact_inertia``: the three bodies of the impact carry a rotational inertia of
  :data:`IMPACT_INERTIA` (1e-4 kg m^2 each, ``InitStepToStepParams.m``) that the swing ignores.
- ``impact_units``: the impact converts angular rates that are already in rad/s from degrees
  again (the swing leg's rate before the push-off; both legs' rates before the heel strike), so
  those rates enter the inertia terms divided by 57.3. Only matters with ``impact_inertia``.
- ``octave_kinematics``: the initial configuration from ``InitialConditionTransformation.m``
  (acos formulas) and the degree round trips of the leg swap. Arithmetic only: the same angles
  as the text to ~1e-15 rad.
- ``time_limit``: the swing window is 1.5 s, whose 1500 samples are 1499 updates, whatever
  ``ModelParams.max_step_time`` says.
- ``hip_check_off``: no "hip at/below the terrain" fall (the appendix has none).
- ``recross_falls``: the whole window is integrated and a height crossed more than once counts
  as fallen (``status.RECROSSED``).
- ``output_sample_early``: the next state of every height but the last is taken one sample
  before the crossing; the last height's duration is one sample late (both from the
  appendix's ``floor(linear_index / K)``).
- ``fallen_states``: fallen heights report the appendix's state at the window's last sample
  (X3 = 0, X4 = the last interleg rate) instead of zeros, and duration 0.
- ``distance_row``: the step distance is X1 of the *second* height's next state (linear
  indexing of a K x 4 matrix), broadcast to every height; 0 if every height fell.
- ``energy_window``: the energy is the push-off's kinetic-energy change only, broadcast to every
  height (the hip-work window of ``StepToStepTFarchive`` holds one sample); 0 if all fell.
- ``outcome_checks_off``: no non-physical-outcome statuses (codes 4-7): the appendix reports
  what it integrates.

Variants (the static ``variant`` field, not a switch; ``"table"`` by default). The appendix has
three step functions; ``variant`` picks whose outputs ``step`` returns (docs/fidelity.md):

- ``"table"``: ``StepToStepTFarchive.m``, the table step (today's behaviour, bit for bit).
- ``"get_energy"``: the walking table as ``GenerateMasterDynamicsTable.m`` (walking copy) built
  it: every output from ``StepToStepTFarchive`` except the energy, which it overwrote with that of
  ``StepToStepGetEnergy.m`` (seed lines ~2034-2042). That energy is the push-off's work plus
  sum |E_j - E_{j-1}| of the total energy (``EnergyComputationOneStep.m``: PE - PE(1) + KE,
  with the 1e-4 kg m^2 inertias and their deg/rad slip) over samples 1..n of a separate 0.75 s
  run (``t_max = 0.75``), n = min(final_index(1), 750): final_index(1) is the smallest
  column-major linear index (c - 1) K + r of a first crossing (row r, sample c), so n < 750 only
  for a crossing in the first ~750/K samples. The run's last two samples carry
  ``BipedOneStepEOM.m``'s quirk: sample 749 has sample 750's rates and sample 750 zero rates.
  Broadcast to every height, also when every height fell (GetEnergy has no such test).
- ``"goa"``: ``StepToStepGOA.m`` (walking copy, seed ~3416-3627; the GA and the tuner's
  ``GetHeuristicFitness.m`` call it with one height), computed for each height as if called with
  that height alone: a 0.75 s window with ``time_limit`` (749 updates, else max_step_time);
  c = the sample of the first crossing (window + 1 if none); it pushes ``final_index - 1``, so
  the state is the one at sample c - 1 (rates X3, X4 of the window's last sample are 0, those of
  the second-to-last are the final ones), the distance is that state's X2 (the swing foot's
  ``SwLeg_position(.,1) - IC_StLeg_position(1)``, not the table's row-2 X1), the duration is
  (c - 1) dt, and the energy is the push-off's work plus sum |dE| over samples 1..min(c, window)
  (as for ``"get_energy"``). It falls (``status.TIMED_OUT``) with no crossing, and
  (``status.NOT_CONVERGED``) when no sample 1..c-1 has |alpha - alpha_des| < 1 deg and
  |alpha_dot| < 5 deg/s (``meet_threshold_vec``, thresholds [1, 5] as every caller passes).
  ``convergence_height`` [K] is its ``y_converged`` (the swing-foot height at the first such
  sample, else the lowest over 1..c-1); ``max_backward_rate`` [K] is -``min_stance_angvel``
  (largest theta1_dot over samples 1..window-1 of the whole window, the last of them with the
  final rates). Fallen heights keep these states, distances, times and energies. The output
  switches (``recross_falls``, ``output_sample_early``, ``fallen_states``, ``distance_row``,
  ``energy_window``, ``outcome_checks_off``) do not apply: GOA has its own. Assumes
  ``hip_check_off`` (the appendix has no hip test).

Not reproduced: the GA-section copy of ``StepToStepGOA`` (``variants/ga_section``: t_max = 2.0, no
``final_index - 1``, and a ``BipedOneStepEOM`` whose ``SwLCG_velocity`` lacks parentheses).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp

IMPACT_INERTIA = 1e-4
"""Rotational inertia of each body in the appendix's impact [kg m^2]."""
APPENDIX_TIME_LIMIT_S = 1.5
"""The appendix's swing window ``t_max`` [s] (``StepToStepTFarchive.m``)."""
APPENDIX_SHORT_WINDOW_S = 0.75
"""``t_max`` [s] of ``StepToStepGetEnergy.m`` and the walking copy of ``StepToStepGOA.m``."""
VARIANTS = ("table", "get_energy", "goa")
"""Values of :attr:`AppendixMechanics.variant` (see the module docstring)."""


class AppendixMechanics(eqx.Module):
    """Which appendix-code behaviours the step reproduces (see the module docstring).

    All switches are static bools; ``AppendixMechanics()`` (all ``False``, variant ``"table"``) is
    the text-faithful step, :meth:`full` the appendix's ``StepToStepTFarchive``. ``variant``
    (static str, one of :data:`VARIANTS`) picks which appendix step function's outputs are
    returned; it is not a switch (see the module docstring).
    """

    push_off_frame: bool = eqx.field(static=True, default=False)
    swap_rate: bool = eqx.field(static=True, default=False)
    impact_inertia: bool = eqx.field(static=True, default=False)
    impact_units: bool = eqx.field(static=True, default=False)
    octave_kinematics: bool = eqx.field(static=True, default=False)
    time_limit: bool = eqx.field(static=True, default=False)
    hip_check_off: bool = eqx.field(static=True, default=False)
    recross_falls: bool = eqx.field(static=True, default=False)
    output_sample_early: bool = eqx.field(static=True, default=False)
    fallen_states: bool = eqx.field(static=True, default=False)
    distance_row: bool = eqx.field(static=True, default=False)
    energy_window: bool = eqx.field(static=True, default=False)
    outcome_checks_off: bool = eqx.field(static=True, default=False)
    variant: str = eqx.field(static=True, default="table")

    def __check_init__(self):
        for name in switch_names():
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"AppendixMechanics.{name}={getattr(self, name)!r}: must be "
                                 "a bool")
        if self.variant not in VARIANTS:
            raise ValueError(f"AppendixMechanics.variant={self.variant!r}: must be one of "
                             f"{VARIANTS}")

    @classmethod
    def full(cls, variant: str = "table") -> AppendixMechanics:
        """Every switch on: the appendix's step as it ran in Octave (``variant``: which step
        function, default the table's ``StepToStepTFarchive``)."""
        return cls(**{name: True for name in switch_names()}, variant=variant)

    @classmethod
    def only(cls, name: str) -> AppendixMechanics:
        """One switch on, the rest off (``ValueError`` for an unknown switch name)."""
        if name not in switch_names():
            raise ValueError(f"AppendixMechanics.only({name!r}): unknown switch; one of "
                             f"{switch_names()}")
        return cls(**{name: True})

    @property
    def any(self) -> bool:
        return self.variant != "table" or any(getattr(self, n) for n in switch_names())


def switch_names() -> tuple[str, ...]:
    """Names of the :class:`AppendixMechanics` switches (its bool fields; not ``variant``), in
    declaration order."""
    return tuple(f.name for f in dataclasses.fields(AppendixMechanics) if f.name != "variant")


def energy_window_samples(params) -> int:
    """Samples W of the variant's energy window: ``"goa"`` its whole window (max_updates + 1),
    ``"get_energy"`` min(0.75 s / dt, max_updates + 1); 0 for ``"table"``."""
    v = params.mechanics.variant
    if v == "goa":
        return params.max_updates + 1
    if v == "get_energy":
        return min(int(round(APPENDIX_SHORT_WINDOW_S / params.dt)), params.max_updates + 1)
    return 0


def octave_pe(params, t):
    """Potential energy [J] of the three masses (``EnergyComputationOneStep.m``'s PE), from the
    trig terms ``t`` of a joint state (stance foot at height 0)."""
    L, b, m, mh = params.leg_length, params.leg_com, params.leg_mass, params.hip_mass
    y_hip = L * t.s1
    return params.gravity * (mh * y_hip + m * ((L - b) * t.s1) + m * (y_hip + b * t.s12))


def octave_ke(params, t, w):
    """Kinetic energy [J] as ``EnergyComputationOneStep.m`` computes it: the three point masses
    plus 0.5 I (omega * pi/180)^2 for the stance and swing legs (rates already in rad/s, the
    appendix's units slip; the hip body's rate is 0). ``w`` [2] joint rates [rad/s]."""
    L, b, m, mh = params.leg_length, params.leg_com, params.leg_mass, params.hip_mass
    w1, w12 = w[0], w[0] + w[1]
    vhx, vhy = -L * w1 * t.s1, L * w1 * t.c1
    r = (L - b) / L
    vsx, vsy = vhx + (-b * t.s12 * w12), vhy + b * t.c12 * w12
    k = 0.5 * mh * (vhx**2 + vhy**2) + 0.5 * m * ((r * vhx)**2 + (r * vhy)**2)
    k = k + 0.5 * m * (vsx**2 + vsy**2)
    d = jnp.pi / 180
    return k + 0.5 * IMPACT_INERTIA * (w1 * d)**2 + 0.5 * IMPACT_INERTIA * (w12 * d)**2


def to_mechanics(value) -> AppendixMechanics:
    """``"text"`` -> all off, ``"appendix"`` -> :meth:`AppendixMechanics.full`, or the instance."""
    if isinstance(value, AppendixMechanics):
        return value
    if value == "text":
        return AppendixMechanics()
    if value == "appendix":
        return AppendixMechanics.full()
    raise ValueError(f"ModelParams.mechanics={value!r}: must be 'text', 'appendix' or an "
                     "AppendixMechanics")


def octave_initial_angles(x, leg_length):
    """``InitialConditionTransformation.m`` + ``BipedOneStepEOM.m``'s conversion, as computed.

    x [4] Poincaré state (SI) -> (theta1, theta2) [rad] of the pre-impact joint state. Valid
    for physical states (the formula's square root is real there).
    """
    x1 = x[0] / leg_length
    x2 = x[1] / leg_length
    s = x1**2 + x2**2
    root = jnp.sqrt(jnp.maximum(4 * x1**2 * x2**2 - x1**4 * x2**2 + 4 * x2**4
                                - 2 * x1**2 * x2**4 - x2**6, 0.0))
    c1 = (-x1**2 - x2**2 + x1**4 / s + (x1**2 * x2**2) / s - (x1 * root) / s) / (2 * x2)
    c2 = (x1**2 / (2 * x2) - x2 / 2 - x1**4 / (2 * x2 * s) - (x1**2 * x2) / (2 * s)
          + (x1 * root) / (2 * x2 * s))
    th1 = jnp.pi - jnp.arccos(jnp.clip(c1, -1.0, 1.0))
    th2 = jnp.pi - (-jnp.arccos(jnp.clip(c2, -1.0, 1.0)))
    stance_deg = (th1 - jnp.pi / 2) * 180 / jnp.pi
    swing_deg = (-1 * (th2 + jnp.pi / 2 - 2 * jnp.pi)) * 180 / jnp.pi
    theta1 = 1 * (stance_deg * jnp.pi / 180) + jnp.pi / 2
    theta2 = jnp.pi - swing_deg * jnp.pi / 180 - stance_deg * jnp.pi / 180
    return theta1, theta2


def octave_swap_angles(q):
    """``SwitchStanceOneStepEOM.m``'s new (theta1, theta2) [rad] from pre-impact q [4], via the
    appendix's degree angles (Base_angle, SwLeg_angle)."""
    base = (q[0] - jnp.pi / 2) * 180 / jnp.pi
    swleg = -q[1] * 180 / jnp.pi + 180 - base
    ic_base = -swleg
    ic_swleg = -base
    theta1 = 1 * (ic_base * jnp.pi / 180) + jnp.pi / 2
    theta2 = jnp.pi - ic_swleg * jnp.pi / 180 - ic_base * jnp.pi / 180
    return theta1, theta2


def rad_deg_rad(w):
    """A rate [rad/s] through the appendix's deg/s round trip (w * 180/pi then * pi/180)."""
    return (w * 180 / jnp.pi) * jnp.pi / 180


def monte_carlo_probs(key, sigma, heights, n_samples: int = 1_000_000, decimals: int = 4):
    """The appendix's terrain distribution (``ComputeProbDistribution.m``), traceable.

    ``n_samples`` draws of N(0, sigma^2) [m] (the appendix ignores its ``mean_value``) binned
    on ``heights`` [K] by midpoints (outer bins open), then rounded to ``decimals`` decimals
    and renormalised. Returns probs [K] in the order of ``heights``. PRNG key first.
    """
    import jax

    h = jnp.asarray(heights)
    order = jnp.argsort(h)
    hs = h[order]
    mids = 0.5 * (hs[1:] + hs[:-1])
    samples = sigma * jax.random.normal(key, (n_samples,), dtype=hs.dtype)
    idx = jnp.searchsorted(mids, samples, side="left")  # bin i holds (mid_{i-1}, mid_i]
    counts = jnp.zeros(hs.shape[0], hs.dtype).at[idx].add(1.0)
    p = counts / n_samples
    rounded = jnp.round(p * 10.0**decimals)
    return jnp.zeros_like(hs).at[order].set(rounded / jnp.sum(rounded))


__all__ = ["APPENDIX_SHORT_WINDOW_S", "APPENDIX_TIME_LIMIT_S", "AppendixMechanics", "VARIANTS",
           "energy_window_samples", "octave_ke", "octave_pe", "IMPACT_INERTIA", "monte_carlo_probs",
           "octave_initial_angles", "octave_swap_angles", "rad_deg_rad", "switch_names",
           "to_mechanics"]
