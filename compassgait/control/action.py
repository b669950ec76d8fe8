"""The step action: step size, push-off impulse and a gain-scheduled PD hip controller."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from compassgait import thesis
from compassgait._validate import concrete
from compassgait.control.base import Controller


class Action(Controller):
    """One control action (SI units): the thesis's gain-scheduled PD implementation of the
    :class:`~compassgait.control.base.Controller` protocol, and the default controller.

    Fields:
        alpha_des: desired interleg angle alpha_des [rad] (> 0), the step size.
        impulse: push-off impulse magnitude P [N·s] (>= 0).
        kp: proportional gains per sector [S] [N·m/rad].
        kd: derivative gains per sector [S] [N·m·s/rad].
        sector_bounds: increasing boundaries on r = alpha / alpha_des [S - 1].

    Stacked actions (leading batch axes on every field) ``jax.vmap`` like any pytree.
    Construct from the thesis's per-degree units with :meth:`from_per_degree`.
    """

    alpha_des: jnp.ndarray
    impulse: jnp.ndarray
    kp: jnp.ndarray
    kd: jnp.ndarray
    sector_bounds: jnp.ndarray

    def __init__(self, alpha_des, impulse, kp, kd, sector_bounds=thesis.SECTOR_BOUNDS):
        self.alpha_des = jnp.asarray(alpha_des)
        self.impulse = jnp.asarray(impulse)
        self.kp = jnp.asarray(kp)
        self.kd = jnp.asarray(kd)
        self.sector_bounds = jnp.asarray(sector_bounds)

    def __check_init__(self):
        nb = self.sector_bounds.shape[-1] if self.sector_bounds.ndim else 0
        for name in ("kp", "kd"):
            arr = getattr(self, name)
            if arr.ndim == 0 or arr.shape[-1] != nb + 1:
                raise ValueError(
                    f"Action.{name}: expected {nb + 1} sector gains (len(sector_bounds) + 1), "
                    f"got shape {arr.shape}")
        a = concrete(self.alpha_des)
        if a is not None and not np.all(np.isfinite(a) & (a > 0) & (a < np.pi)):
            raise ValueError(f"Action.alpha_des={a}: must lie in (0, pi) rad")
        p = concrete(self.impulse)
        if p is not None and not np.all(np.isfinite(p) & (p >= 0)):
            raise ValueError(f"Action.impulse={p}: must be finite and >= 0 N·s")
        for name in ("kp", "kd"):
            g = concrete(getattr(self, name))
            if g is not None and not np.all(np.isfinite(g)):
                raise ValueError(f"Action.{name}: contains NaN or inf")
        bnd = concrete(self.sector_bounds)
        if bnd is not None and not np.all(np.isfinite(bnd)):
            raise ValueError(f"Action.sector_bounds={bnd}: must be finite (bounds on "
                             "alpha / alpha_des)")
        if (bnd is not None and bnd.ndim >= 1 and bnd.shape[-1] > 1
                and not np.all(np.diff(bnd, axis=-1) > 0)):
            raise ValueError(f"Action.sector_bounds={bnd}: must be strictly increasing")

    @classmethod
    def from_per_degree(cls, alpha_des_deg, impulse, kp_per_deg, kd_per_deg,
                        sector_bounds=thesis.SECTOR_BOUNDS) -> Action:
        """The thesis's units: alpha_des in degrees, gains in N·m/deg and N·m·s/deg."""
        return cls(alpha_des=np.asarray(alpha_des_deg, dtype=np.float64) * thesis.DEG,
                   impulse=np.asarray(impulse, dtype=np.float64),
                   kp=thesis.gains_si(kp_per_deg), kd=thesis.gains_si(kd_per_deg),
                   sector_bounds=np.asarray(sector_bounds, dtype=np.float64))

    @classmethod
    def ramped(cls, alpha_des, impulse, kp_scale=1.0, kd_scale=1.0) -> Action:
        """Fig. 4.12's mean ramped profile scaled by (kp_scale, kd_scale); alpha_des in rad."""
        return cls(alpha_des=alpha_des, impulse=impulse,
                   kp=kp_scale * thesis.gains_si(thesis.RAMPED_KP_PER_DEG),
                   kd=kd_scale * thesis.gains_si(thesis.RAMPED_KD_PER_DEG))

    @classmethod
    def flat(cls, alpha_des, impulse, kp_scale=1.0, kd_scale=1.0) -> Action:
        """The flat profile (the ramped profile's means in every sector); alpha_des in rad."""
        return cls(alpha_des=alpha_des, impulse=impulse,
                   kp=kp_scale * thesis.gains_si(thesis.FLAT_KP_PER_DEG),
                   kd=kd_scale * thesis.gains_si(thesis.FLAT_KD_PER_DEG))

    @classmethod
    def robustness_pd(cls, alpha_des) -> Action:
        """Chapter 5's plain PD: KP 10 N·m/deg, KD 1 N·m·s/deg, P 2 N·s, bounds (-1, 1)."""
        pd = thesis.ROBUSTNESS_PD
        nsec = len(pd["sector_bounds"]) + 1
        return cls.from_per_degree(np.asarray(alpha_des) / thesis.DEG, pd["impulse"],
                                   [pd["kp_per_deg"]] * nsec, [pd["kd_per_deg"]] * nsec,
                                   pd["sector_bounds"])

    @property
    def num_sectors(self) -> int:
        return int(self.kp.shape[-1])

    def torque(self, alpha, alpha_dot, t=None):
        """The gain-scheduled PD torque [N·m] (:func:`control_torque`); ``t`` is unused."""
        return control_torque(self, alpha, alpha_dot)


def stack_actions(actions) -> Action:
    """Stack a sequence of actions with equal sector counts into one batched Action [A]
    (:func:`compassgait.control.base.stack_controllers` stacks any one controller type)."""
    import jax

    actions = list(actions)
    if not actions:
        raise ValueError("stack_actions: empty sequence of actions")
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *actions)


def control_torque(action: Action, alpha, alpha_dot):
    """Gain-scheduled PD torque [N·m]: sector k = #(bounds < alpha/alpha_des),
    tau = KP_k (alpha_des - alpha) - KD_k alpha_dot."""
    ratio = alpha / action.alpha_des
    # Sector k = number of (increasing) bounds strictly below r, selected by a chain of
    # elementwise selects rather than a gather, so it vectorises under vmap.
    kp, kd = action.kp[..., 0], action.kd[..., 0]
    for i in range(action.sector_bounds.shape[-1]):
        above = ratio > action.sector_bounds[..., i]
        kp = jnp.where(above, action.kp[..., i + 1], kp)
        kd = jnp.where(above, action.kd[..., i + 1], kd)
    return kp * (action.alpha_des - alpha) - kd * alpha_dot


__all__ = ["Action", "control_torque", "stack_actions"]
