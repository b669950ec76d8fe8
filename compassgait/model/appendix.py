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
three step functions (``StepToStepGOA`` printed twice); ``variant`` picks whose outputs ``step``
returns (docs/fidelity.md):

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
- ``"goa_ga"``: ``StepToStepGOA.m`` as the GA section prints it (seed ~6187-6403, with that
  section's ``BipedOneStepEOM.m``, seed ~5387-5726; ``shared/refdata/appendix_octave/variants/
  ga_section``): the copy printed with (and so presumably run by) the thesis's GA
  (``genopt3m1.m``). As ``"goa"`` except: a 2.0 s window with ``time_limit`` (1999 updates, 2000
  samples W); no ``final_index - 1``, so the state, the distance (its X2) and the convergence
  search are those of sample c itself (with the window's rate quirk: sample W-1 has the final
  rates, sample W zero rates) and the duration is c dt (one sample *later* than the crossing time
  (c - 1) dt that ``"goa"`` reports); with no crossing final_index = ``length(HitCheck_raw) - 1`` =
  W (that copy has no "1 - sum(row)" no-hit column), the state at sample W (X3 = X4 = 0) and the
  duration W dt = 2.0 s; it falls (``status.TIMED_OUT``) when c = W, i.e. with no crossing *or a
  crossing at the last sample* (``is_fallen = (final_index == length(HitCheck_raw) - 1)``), and
  (``status.NOT_CONVERGED``) when no sample 1..c meets the thresholds; y_converged's fallback is
  the lowest swing-foot height over samples 1..c. Its ``BipedOneStepEOM`` prints ``SwLCG_velocity``
  without the inner parentheses, ``-b sin(theta1+theta2).*theta_dot1_vec+theta_dot2_vec`` (and
  ``+b cos(...)``), i.e. the swing leg's centre of mass moves at (v_x + theta2_dot,
  v_y + theta2_dot) with v = the hip's velocity plus b theta1_dot (-sin, cos)(theta1+theta2)
  instead of b (theta1_dot + theta2_dot) (-sin, cos)(theta1+theta2). That velocity is used
  twice: (1) by ``EnergyComputationOneStep``'s swing-leg kinetic energy, so every sample's E_j and
  hence the sum |dE| (which grows several-fold: the SCT of the tuner points is 6-8 times that with
  the parentheses restored); (2) by ``ImpulseComputationEOM``'s pre-push-off swing-leg velocity
  (the ``t_max = 0`` run's sample 1, the pre-impact rates), i.e. the push-off's momentum balance
  and its KE1, so the post-impact state and the push-off work change with the pre-impact X4 (the
  slip is theta2_dot times a configuration term; nothing changes at X4 = 0, as in every
  ``cases_c`` point). Positions, the swing's dynamics, the crossing test, y_converged and
  min_stance_angvel use angles and rates only and are untouched. The x > 0.05 mask of that copy is
  a row vector instead of ``position_mat``: the same mask for the single height GOA is called with
  (and, broadcast, for several). Not a switch: ``"goa_ga_parens"`` (accepted, not in
  :data:`VARIANTS`) is ``"goa_ga"`` with the parentheses restored (``variants/ga_section_parens``,
  not as printed), a sensitivity check only.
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
APPENDIX_GA_WINDOW_S = 2.0
"""``t_max`` [s] of the GA section's copy of ``StepToStepGOA.m`` (variant ``"goa_ga"``)."""
VARIANTS = ("table", "get_energy", "goa", "goa_ga")
"""Values of :attr:`AppendixMechanics.variant` (see the module docstring)."""
_SENSITIVITY_VARIANTS = ("goa_ga_parens",)
"""Also accepted, not as printed: ``"goa_ga"`` with ``SwLCG_velocity``'s parentheses restored."""
GOA_VARIANTS = ("goa", "goa_ga", "goa_ga_parens")
"""The variants that return ``StepToStepGOA``'s outputs (walking copy, GA copy, its sensitivity
twin)."""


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
        if self.variant not in VARIANTS + _SENSITIVITY_VARIANTS:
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


def variant_window_s(variant: str) -> float:
    """``t_max`` [s] of the window that ``time_limit`` imposes for a variant: 0.75 s for the
    walking GOA, 2.0 s for the GA section's GOA, 1.5 s (``StepToStepTFarchive``) otherwise."""
    if variant == "goa":
        return APPENDIX_SHORT_WINDOW_S
    if variant in GOA_VARIANTS:
        return APPENDIX_GA_WINDOW_S
    return APPENDIX_TIME_LIMIT_S


def swing_com_unparenthesised(mechanics) -> bool:
    """Whether ``SwLCG_velocity`` is the GA-section copy's, printed without its inner
    parentheses (variant ``"goa_ga"``; static)."""
    return mechanics.variant == "goa_ga"


def swing_com_velocity_slip(params, q):
    """The GA-section ``SwLCG_velocity`` minus the true swing-leg CoM velocity [2] at joint state
    q [4]: theta2_dot (1 + b sin(theta1+theta2), 1 - b cos(theta1+theta2)) (variant
    ``"goa_ga"``; the true one has b (theta1_dot + theta2_dot) where the printed code has
    b theta1_dot + theta2_dot)."""
    b = params.leg_com
    a = q[0] + q[1]
    return q[3] * jnp.stack([1.0 + b * jnp.sin(a), 1.0 - b * jnp.cos(a)])


def energy_window_samples(params) -> int:
    """Samples W of the variant's energy window: the GOA variants their whole window
    (max_updates + 1), ``"get_energy"`` min(0.75 s / dt, max_updates + 1); 0 for ``"table"``."""
    v = params.mechanics.variant
    if v in GOA_VARIANTS:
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
    appendix's units slip; the hip body's rate is 0). ``w`` [2] joint rates [rad/s]. Variant
    ``"goa_ga"``: the swing leg's CoM velocity as its ``BipedOneStepEOM`` prints it, without
    the inner parentheses (b theta1_dot + theta2_dot for b (theta1_dot + theta2_dot))."""
    L, b, m, mh = params.leg_length, params.leg_com, params.leg_mass, params.hip_mass
    w1, w12 = w[0], w[0] + w[1]
    vhx, vhy = -L * w1 * t.s1, L * w1 * t.c1
    r = (L - b) / L
    if swing_com_unparenthesised(params.mechanics):
        vsx, vsy = vhx + (-b * t.s12 * w1 + w[1]), vhy + (b * t.c12 * w1 + w[1])
    else:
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


__all__ = [
    "APPENDIX_GA_WINDOW_S", "APPENDIX_SHORT_WINDOW_S", "APPENDIX_TIME_LIMIT_S",
    "AppendixMechanics", "GOA_VARIANTS", "IMPACT_INERTIA", "VARIANTS", "energy_window_samples",
    "monte_carlo_probs", "octave_initial_angles", "octave_ke", "octave_pe", "octave_swap_angles",
    "rad_deg_rad", "swing_com_unparenthesised", "swing_com_velocity_slip", "switch_names",
    "to_mechanics", "variant_window_s",
]
