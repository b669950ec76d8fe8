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

The walking-evaluation step (``StepToStepGetEnergy``: a 0.75 s window, energy from total-energy
differences) and the GA step (``StepToStepGOA``: 2.0 s window in the GA copy) are not
reproduced (see docs/fidelity.md).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp

IMPACT_INERTIA = 1e-4
"""Rotational inertia of each body in the appendix's impact [kg m^2]."""
APPENDIX_TIME_LIMIT_S = 1.5
"""The appendix's swing window ``t_max`` [s] (``StepToStepTFarchive.m``)."""


class AppendixMechanics(eqx.Module):
    """Which appendix-code behaviours the step reproduces (see the module docstring).

    All fields are static bools; ``AppendixMechanics()`` (all ``False``) is the text-faithful
    step, :meth:`full` the appendix's ``StepToStepTFarchive``.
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

    def __check_init__(self):
        for f in dataclasses.fields(self):
            if not isinstance(getattr(self, f.name), bool):
                raise ValueError(f"AppendixMechanics.{f.name}={getattr(self, f.name)!r}: must be "
                                 "a bool")

    @classmethod
    def full(cls) -> AppendixMechanics:
        """Every switch on: the appendix's table step as it ran in Octave."""
        return cls(**{f.name: True for f in dataclasses.fields(cls)})

    @classmethod
    def only(cls, name: str) -> AppendixMechanics:
        """One switch on, the rest off (``ValueError`` for an unknown switch name)."""
        if name not in switch_names():
            raise ValueError(f"AppendixMechanics.only({name!r}): unknown switch; one of "
                             f"{switch_names()}")
        return cls(**{name: True})

    @property
    def any(self) -> bool:
        return any(getattr(self, f.name) for f in dataclasses.fields(self))


def switch_names() -> tuple[str, ...]:
    """Names of the :class:`AppendixMechanics` switches, in declaration order."""
    return tuple(f.name for f in dataclasses.fields(AppendixMechanics))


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


__all__ = ["APPENDIX_TIME_LIMIT_S", "AppendixMechanics", "IMPACT_INERTIA", "monte_carlo_probs",
           "octave_initial_angles", "octave_swap_angles", "rad_deg_rad", "switch_names",
           "to_mechanics"]
