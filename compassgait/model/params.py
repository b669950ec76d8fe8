"""Model parameters of the compass-gait walker as an immutable pytree."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from compassgait._validate import concrete
from compassgait.model.appendix import (
    AppendixMechanics,
    to_mechanics,
    variant_window_s,
)

INTEGRATORS = ("semi_implicit_euler", "rk4")
"""Supported swing integrators. ``semi_implicit_euler`` is the thesis's (default)."""
MAX_UPDATES_LIMIT = 10_000_000
"""Upper bound on max_step_time / dt (a 'sane number of steps')."""
DT_DIVIDE_RTOL = 1e-6
"""How close max_step_time / dt must be to an integer."""


class ModelParams(eqx.Module):
    """Physical and numerical parameters (SI units).

    Legs are massless rods of ``leg_length`` with a point mass ``leg_mass`` at ``leg_com``
    metres from the hip; the hip is a point mass ``hip_mass``. ``slope`` is the ramp angle
    [rad], positive downhill in the walking direction; all coordinates are in the ramp frame.
    ``dt`` [s] is the fixed integration step, ``max_step_time`` [s] the longest swing before a
    step counts as fallen, ``scuff_clearance`` [m] the distance the swing foot must be ahead of
    the stance pivot before a terrain crossing counts (leg retraction).

    ``check_liftoff=True`` also reports a step whose stance foot would lift off (a negative
    ground normal force before the crossing) as ``status.STANCE_LIFTOFF``. It is off by default
    because the thesis's model pins the stance foot (the pivot may pull): its walking steps
    start with a large hip torque that makes the normal force negative right after the impact
    (about -141 N at Table 6.1's state and walking action), so the check would fail them all.

    ``mechanics`` selects the step's mechanics: ``"text"`` (default, the thesis's text),
    ``"appendix"`` (the appendix code's step as it ran in Octave) or an
    :class:`~compassgait.model.appendix.AppendixMechanics` with one switch per appendix defect
    (stored as an ``AppendixMechanics``; all switches off is ``"text"``).

    ``dt``, ``max_step_time``, ``integrator``, ``check_liftoff`` and ``mechanics`` are static:
    they fix loop lengths and code paths. The other fields are array leaves, so stacked params
    ``vmap``.
    """

    leg_mass: float | jnp.ndarray = 2.0
    hip_mass: float | jnp.ndarray = 2.0
    leg_length: float | jnp.ndarray = 1.0
    leg_com: float | jnp.ndarray = 0.5
    gravity: float | jnp.ndarray = 9.81
    slope: float | jnp.ndarray = 0.0
    scuff_clearance: float | jnp.ndarray = 0.05
    dt: float = eqx.field(static=True, default=1e-3)
    max_step_time: float = eqx.field(static=True, default=5.0)
    integrator: str = eqx.field(static=True, default="semi_implicit_euler")
    check_liftoff: bool = eqx.field(static=True, default=False)
    mechanics: AppendixMechanics = eqx.field(static=True, default="text",
                                             converter=to_mechanics)

    def __check_init__(self):
        for name in ("leg_mass", "hip_mass", "leg_length", "gravity"):
            v = concrete(getattr(self, name))
            if v is not None and not np.all(np.isfinite(v) & (v > 0)):
                raise ValueError(f"ModelParams.{name}={v}: must be finite and > 0")
        L = concrete(self.leg_length)
        b = concrete(self.leg_com)
        if b is not None:
            upper = L if L is not None else np.inf
            if not np.all(np.isfinite(b) & (b > 0) & (b < upper)):
                raise ValueError(
                    f"ModelParams.leg_com={b}: must lie in (0, leg_length={L}) "
                    "(distance of the leg mass from the hip)")
        c = concrete(self.scuff_clearance)
        if c is not None:
            reach = 2 * L if L is not None else np.inf
            if not np.all(np.isfinite(c) & (c >= 0) & (c < reach)):
                raise ValueError(
                    f"ModelParams.scuff_clearance={c}: must lie in [0, 2*leg_length={reach})")
        s = concrete(self.slope)
        if s is not None and not np.all(np.isfinite(s) & (np.abs(s) < np.pi / 4)):
            raise ValueError(f"ModelParams.slope={s}: must lie in (-pi/4, pi/4) rad")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"ModelParams.dt={self.dt}: must be > 0 seconds")
        if not (np.isfinite(self.max_step_time) and self.max_step_time > 0):
            raise ValueError(f"ModelParams.max_step_time={self.max_step_time}: must be > 0 s")
        n = self.max_step_time / self.dt
        if not (1 <= round(n) <= MAX_UPDATES_LIMIT) or abs(n - round(n)) > DT_DIVIDE_RTOL * n:
            raise ValueError(
                f"ModelParams.dt={self.dt}: max_step_time/dt = {n:.6g} must be an integer in "
                f"[1, {MAX_UPDATES_LIMIT}]")
        if self.integrator not in INTEGRATORS:
            raise ValueError(
                f"ModelParams.integrator={self.integrator!r}: must be one of {INTEGRATORS}")

    @property
    def max_updates(self) -> int:
        """Number of integration updates in ``max_step_time`` (static int); with the appendix's
        ``time_limit`` switch, the 1499 updates of its 1.5 s window (1500 samples at 1 ms), or
        the variant's window (``"goa"`` 0.75 s, ``"goa_ga"`` 2.0 s; ``variant_window_s``)."""
        if self.mechanics.time_limit:
            t_max = variant_window_s(self.mechanics.variant)
            return int(round(t_max / self.dt)) - 1
        return int(round(self.max_step_time / self.dt))

    @property
    def total_mass(self):
        """M = 2 m + m_h [kg] (normalises the specific cost of transport)."""
        return 2 * self.leg_mass + self.hip_mass


class Lumped(eqx.Module):
    """Lumped acrobot parameters of Eq. 2.1-2.4 (appendix form)."""

    m1: jnp.ndarray
    l1: jnp.ndarray
    lc1: jnp.ndarray
    lc2: jnp.ndarray
    inertia: jnp.ndarray


def lumped(params: ModelParams) -> Lumped:
    """m1 = m2 = m + m_h/2, lc1 = L - b m/m1, lc2 = L - lc1, I = m(b - lc2)^2 + m_h lc2^2 / 2."""
    m, mh, L, b = params.leg_mass, params.hip_mass, params.leg_length, params.leg_com
    m1 = m + mh / 2
    lc1 = L - b * m / m1
    lc2 = L - lc1
    inertia = m * (b - lc2) ** 2 + 0.5 * mh * lc2**2
    return Lumped(m1=m1, l1=L, lc1=lc1, lc2=lc2, inertia=inertia)


def stack_params(params_list) -> ModelParams:
    """Stack ModelParams (equal static fields) into one batched ModelParams [P] for vmap."""
    import jax

    items = list(params_list)
    if not items:
        raise ValueError("stack_params: empty sequence of params")
    statics = {(p.dt, p.max_step_time, p.integrator, p.check_liftoff, p.mechanics)
               for p in items}
    if len(statics) > 1:
        raise ValueError(f"stack_params: static fields (dt, max_step_time, integrator, "
                         f"check_liftoff, mechanics) differ: {sorted(map(repr, statics))}; only "
                         "array fields can be batched")
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *items)


__all__ = [
    "DT_DIVIDE_RTOL", "INTEGRATORS", "Lumped", "MAX_UPDATES_LIMIT", "ModelParams", "lumped",
    "stack_params",
]
