"""The controller protocol: what the step needs from a low-level controller.

A controller is an immutable ``equinox.Module`` pytree with two fields the step itself reads
and one method the swing calls at every integration update:

- ``alpha_des`` [rad]: the desired interleg angle (the step size; the convergence probe and the
  appendix variants compare the interleg angle with it),
- ``impulse`` [N·s]: the push-off impulse along the trailing leg before heel strike,
- ``torque(alpha, alpha_dot, t)`` -> hip torque [N·m], held over one update (zero-order hold);
  ``alpha`` = theta2 - pi [rad] the interleg angle as :func:`~compassgait.control.action.
  control_torque` uses it, ``alpha_dot`` [rad/s] its rate, ``t`` [s] the time since the swing
  began (``updates * params.dt``).

``torque`` is traced: it must be written with ``jax.numpy`` on scalars, without Python ``if``
on its inputs, so the step can ``jit`` it and ``vmap`` it over stacked controllers. Every
array field of a stacked controller carries the same leading axis [A]; a stacked set of one
controller type is an action set (:func:`stack_controllers`). Configuration that fixes shapes
or code paths belongs in ``eqx.field(static=True)`` fields.

:class:`~compassgait.control.action.Action` (the thesis's gain-scheduled PD) implements this
protocol and is the default everywhere. :mod:`compassgait.control.feedback` ships two more:
:class:`~compassgait.control.feedback.LinearFeedback` and
:class:`~compassgait.control.feedback.TorqueProfile`.
"""

from __future__ import annotations

import abc
import hashlib
import inspect

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from compassgait._validate import concrete


class Controller(eqx.Module):
    """Base of every low-level controller (see the module docstring for the protocol).

    Fields (abstract: a subclass declares them as its own fields):
        alpha_des: desired interleg angle [rad], in (0, pi); [] or [A] when stacked.
        impulse: push-off impulse [N·s], >= 0; [] or [A] when stacked.
    Method:
        torque(alpha, alpha_dot, t) -> hip torque [N·m] (scalars in, scalar out; traced).
    """

    alpha_des: eqx.AbstractVar[jnp.ndarray]
    impulse: eqx.AbstractVar[jnp.ndarray]

    @abc.abstractmethod
    def torque(self, alpha, alpha_dot, t):
        """Hip torque [N·m] at interleg angle ``alpha`` [rad] (theta2 - pi), rate
        ``alpha_dot`` [rad/s] and time ``t`` [s] since the swing began."""


def controller_type_name(controller) -> str:
    """``module:QualName`` of a controller's class (how policy files name it)."""
    cls = type(controller)
    return f"{cls.__module__}:{cls.__qualname__}"


def controller_identity(controller) -> dict:
    """JSON-able identity of a controller's *code*: its class name and, for classes defined
    outside the package (whose source the table's step-code version does not cover), the
    sha256 of the class's source (``None`` where Python cannot find it, e.g. a REPL class).

    Table spec hashes and policy files include it, so tables built with different controller
    types (or a user's class whose ``torque`` changed) are never mixed in a cache.
    """
    cls = type(controller)
    out = {"type": controller_type_name(controller)}
    if not cls.__module__.startswith("compassgait."):
        try:
            src = inspect.getsource(cls)
        except (OSError, TypeError):
            src = None
        out["source_sha256"] = None if src is None else hashlib.sha256(src.encode()).hexdigest()
    return out


def num_controllers(controllers) -> int | None:
    """A (the leading axis) of a stacked controller set, or ``None`` for a single one."""
    shape = np.shape(controllers.alpha_des)
    return None if len(shape) == 0 else int(shape[0])


def check_controller(controller, name: str = "action", *,
                     stacked: bool | None = None) -> int | None:
    """The one controller validator of the entry points (``step``, ``step_batch``,
    ``build_table``, ``closed_loop_walks``): a :class:`Controller` whose ``alpha_des`` and
    ``impulse`` are [] (``stacked=False``), [A] with A >= 1 (``stacked=True``) or either
    (``None``), with concrete values finite, alpha_des in (0, pi) rad and impulse >= 0 N·s.
    Every array field of a stacked set must have the leading axis [A]. Traced values pass.
    Returns A (``None`` for a single controller)."""
    if not isinstance(controller, Controller):
        what = ("a stacked Action or another stacked compassgait.control.Controller set "
                "(compassgait.stack_controllers)" if stacked else
                "a compassgait.control.Controller (e.g. an Action)")
        raise ValueError(f"{name}: expected {what}, got {type(controller).__name__}")
    shape = np.shape(controller.alpha_des)
    if np.shape(controller.impulse) != shape:
        raise ValueError(f"{name}.impulse: shape {np.shape(controller.impulse)} differs from "
                         f"alpha_des's {shape}")
    if stacked is True and (len(shape) != 1 or shape[0] == 0):
        raise ValueError(f"{name}: expected a stacked set of controllers with one batch axis "
                         f"[A] (compassgait.stack_controllers), got alpha_des shape {shape}")
    if stacked is False and len(shape) != 0:
        raise ValueError(f"{name}: expected one controller (alpha_des shape []), got "
                         f"alpha_des shape {shape}; pick one with jax.tree_util.tree_map")
    if len(shape) > 1:
        raise ValueError(f"{name}: at most one batch axis [A], got alpha_des shape {shape}")
    if len(shape) == 1:
        for leaf in jax.tree_util.tree_leaves(controller):
            if np.ndim(leaf) == 0 or np.shape(leaf)[0] != shape[0]:
                raise ValueError(f"{name}: every array field of a stacked set needs the "
                                 f"leading axis [A] = [{shape[0]}], found a field of shape "
                                 f"{np.shape(leaf)} ({type(controller).__name__})")
    a = concrete(controller.alpha_des)
    if a is not None and not np.all(np.isfinite(a) & (a > 0) & (a < np.pi)):
        raise ValueError(f"{name}.alpha_des={np.asarray(a).tolist()}: must lie in (0, pi) rad")
    p = concrete(controller.impulse)
    if p is not None and not np.all(np.isfinite(p) & (p >= 0)):
        raise ValueError(f"{name}.impulse={np.asarray(p).tolist()}: must be finite and >= 0 N·s")
    return None if len(shape) == 0 else int(shape[0])


def stack_controllers(controllers) -> Controller:
    """Stack controllers of one type (equal field shapes) into one set [A]: every array field
    gains a leading axis. The result is an action set for tables, policies and walks."""
    controllers = list(controllers)
    if not controllers:
        raise ValueError("stack_controllers: empty sequence of controllers")
    types = {type(c) for c in controllers}
    if len(types) != 1:
        raise ValueError(f"stack_controllers: all controllers must have one type, got "
                         f"{sorted(t.__name__ for t in types)}")
    if not isinstance(controllers[0], Controller):
        raise ValueError(f"stack_controllers: expected compassgait.control.Controller "
                         f"instances, got {type(controllers[0]).__name__}")
    structs = {jax.tree_util.tree_structure(c) for c in controllers}
    if len(structs) != 1:
        raise ValueError("stack_controllers: the controllers' static fields differ (one "
                         "stacked set needs equal static configuration)")
    shapes = [tuple(np.shape(x) for x in jax.tree_util.tree_leaves(c)) for c in controllers]
    if len(set(shapes)) != 1:
        raise ValueError(f"stack_controllers: field shapes differ between controllers "
                         f"({shapes[0]} vs {next(s for s in shapes if s != shapes[0])})")
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *controllers)


def select(controllers: Controller, index) -> Controller:
    """Controller ``index`` of a stacked set [A] (traceable: ``index`` may be a tracer)."""
    return jax.tree_util.tree_map(lambda v: v[index], controllers)


__all__ = ["Controller", "check_controller", "controller_identity", "controller_type_name",
           "num_controllers", "select", "stack_controllers"]
