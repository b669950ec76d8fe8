"""Two controllers beyond the thesis's gain-scheduled PD (both implement
:class:`~compassgait.control.base.Controller`; SI units).

- :class:`LinearFeedback`: hip torque linear in (alpha, alpha_dot) with its own offset,
  ``tau = bias + k_angle (alpha_des - alpha) - k_rate alpha_dot``.
- :class:`TorqueProfile`: a time-indexed feed-forward torque (samples every ``sample_dt_s``
  seconds from the swing's start, linearly interpolated, held at the last sample after it),
  optionally with PD feedback around alpha_des.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from compassgait._validate import concrete
from compassgait.control.base import Controller


def _finite(name: str, value) -> None:
    v = concrete(value)
    if v is not None and not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: contains NaN or inf")


class LinearFeedback(Controller):
    """Linear state feedback: ``tau = bias + k_angle (alpha_des - alpha) - k_rate alpha_dot``.

    Fields ([] each, or [A] when stacked):
        alpha_des: desired interleg angle [rad] in (0, pi).
        impulse: push-off impulse [N·s] >= 0.
        k_angle: angle gain [N·m/rad]; k_rate: rate gain [N·m·s/rad]; bias: constant [N·m].
    With ``bias = 0`` it is the thesis's PD with one sector (an :class:`Action` whose gains are
    equal in every sector gives the same torque).
    """

    alpha_des: jnp.ndarray
    impulse: jnp.ndarray
    k_angle: jnp.ndarray
    k_rate: jnp.ndarray
    bias: jnp.ndarray

    def __init__(self, alpha_des, impulse, k_angle, k_rate, bias=0.0):
        self.alpha_des = jnp.asarray(alpha_des)
        self.impulse = jnp.asarray(impulse)
        self.k_angle = jnp.asarray(k_angle)
        self.k_rate = jnp.asarray(k_rate)
        self.bias = jnp.broadcast_to(jnp.asarray(bias, self.k_angle.dtype),
                                     jnp.shape(self.k_angle))

    def __check_init__(self):
        for name in ("alpha_des", "impulse", "k_angle", "k_rate", "bias"):
            _finite(f"LinearFeedback.{name}", getattr(self, name))

    def torque(self, alpha, alpha_dot, t):
        return self.bias + self.k_angle * (self.alpha_des - alpha) - self.k_rate * alpha_dot


class TorqueProfile(Controller):
    """Time-indexed feed-forward torque with optional PD feedback.

    ``tau(t) = u(t) + kp (alpha_des - alpha) - kd alpha_dot``, where u is the linear
    interpolation of ``torques_nm`` [T] at times ``0, sample_dt_s, 2 sample_dt_s, ...`` (held at
    the last sample after ``(T - 1) sample_dt_s``). With ``kp = kd = 0`` it is open loop.

    Fields (a stacked set adds a leading [A] to each):
        alpha_des [rad] in (0, pi); impulse [N·s] >= 0; torques_nm [T] (T >= 2) [N·m];
        sample_dt_s [s] > 0; kp [N·m/rad], kd [N·m·s/rad] (default 0).
    """

    alpha_des: jnp.ndarray
    impulse: jnp.ndarray
    torques_nm: jnp.ndarray
    sample_dt_s: jnp.ndarray
    kp: jnp.ndarray
    kd: jnp.ndarray

    def __init__(self, alpha_des, impulse, torques_nm, sample_dt_s, kp=0.0, kd=0.0):
        self.alpha_des = jnp.asarray(alpha_des)
        self.impulse = jnp.asarray(impulse)
        self.torques_nm = jnp.asarray(torques_nm)
        dt = jnp.asarray(sample_dt_s)
        self.sample_dt_s = dt
        self.kp = jnp.broadcast_to(jnp.asarray(kp, self.torques_nm.dtype), jnp.shape(dt))
        self.kd = jnp.broadcast_to(jnp.asarray(kd, self.torques_nm.dtype), jnp.shape(dt))

    def __check_init__(self):
        if self.torques_nm.ndim == 0 or self.torques_nm.shape[-1] < 2:
            raise ValueError(f"TorqueProfile.torques_nm: expected T >= 2 samples [T], got "
                             f"shape {self.torques_nm.shape}")
        for name in ("alpha_des", "impulse", "torques_nm", "kp", "kd"):
            _finite(f"TorqueProfile.{name}", getattr(self, name))
        dt = concrete(self.sample_dt_s)
        if dt is not None and not np.all(np.isfinite(dt) & (dt > 0)):
            raise ValueError(f"TorqueProfile.sample_dt_s={np.asarray(dt).tolist()}: must be "
                             "finite and > 0 s")

    def feedforward(self, t):
        """u(t) [N·m]: the interpolated sample at time ``t`` [s] (held beyond the ends)."""
        n = self.torques_nm.shape[-1]
        pos = jnp.clip(t / self.sample_dt_s, 0.0, n - 1.0)
        i = jnp.clip(jnp.floor(pos).astype(jnp.int32), 0, n - 2)
        frac = pos - i
        return self.torques_nm[i] * (1.0 - frac) + self.torques_nm[i + 1] * frac

    def torque(self, alpha, alpha_dot, t):
        return (self.feedforward(t) + self.kp * (self.alpha_des - alpha)
                - self.kd * alpha_dot)


__all__ = ["LinearFeedback", "TorqueProfile"]
