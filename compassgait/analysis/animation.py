"""Stick-figure animation of a closed-loop walk over its sampled terrain (like thesis Fig. 2.5)
and a plot of the walk's state trajectory.

A walk is given as its per-step pre-impact Poincaré states ``xs [N, 4]``, terrain heights
``heights [N]`` and actions (a stacked :class:`~compassgait.control.action.Action` [N]), e.g.
from :func:`compassgait.closed_loop.closed_loop_walks` with ``record=True``. Each step's swing is
re-simulated with :func:`compassgait.trajectory.step_trajectory` (the same code as ``step``)
and placed in the world frame: step n's new stance foot is the previous stance foot plus
(X2, -X1) of its pre-impact state.
"""

from __future__ import annotations

import functools
from pathlib import Path

import jax
import numpy as np

from compassgait import thesis
from compassgait.control.action import Action
from compassgait.model.params import ModelParams
from compassgait.trajectory import step_trajectory_unchecked

DEFAULT_FPS = 25
"""Frames per second of the GIF (one frame every 1/fps s of simulated time)."""


@functools.partial(jax.jit, static_argnames=("n_updates",))
def _walk_traj_jit(params, xs, actions, heights, n_updates):
    return jax.vmap(lambda x, a, h: step_trajectory_unchecked(params, x, a, h, n_updates))(
        xs, actions, heights)


def walk_world_trajectory(params: ModelParams, xs, heights, actions: Action,
                          n_updates: int | None = None) -> dict:
    """World-frame positions of the walk's swings.

    Returns a dict of NumPy arrays: time [T] (s, continuous over the walk), hip [T, 2],
    stance_foot [T, 2], swing_foot [T, 2], q [T, 4] (joint states), step [T] (step number),
    footholds [N + 1, 2] (trailing foot of step 0, then each new stance foot).
    """
    xs = np.asarray(xs, np.float64)
    n_steps = xs.shape[0]
    if xs.ndim != 2 or xs.shape[1] != 4 or n_steps == 0:
        raise ValueError(f"xs: expected pre-step states [N, 4], got shape {xs.shape}")
    heights = np.asarray(heights, np.float64)
    if heights.shape != (n_steps,):
        raise ValueError(f"heights: expected [N] = [{n_steps}], got {heights.shape}")
    n = params.max_updates if n_updates is None else int(n_updates)
    traj = _walk_traj_jit(params, xs, actions, heights, n)
    q_all, act_all = np.asarray(traj.q), np.asarray(traj.active)
    L = float(params.leg_length)
    foot = np.zeros(2)
    feet = [foot.copy()]
    out = {k: [] for k in ("time", "hip", "stance_foot", "swing_foot", "q", "step")}
    t0 = 0.0
    for i in range(n_steps):
        foot = foot + np.array([xs[i, 1], -xs[i, 0]])
        feet.append(foot.copy())
        q = q_all[i][act_all[i]]
        th1, th12 = q[:, 0], q[:, 0] + q[:, 1]
        hip = foot + L * np.stack([np.cos(th1), np.sin(th1)], 1)
        swing = hip + L * np.stack([np.cos(th12), np.sin(th12)], 1)
        t = t0 + params.dt * (np.arange(q.shape[0]) + 1)
        t0 = t[-1] if t.size else t0
        out["time"].append(t)
        out["hip"].append(hip)
        out["stance_foot"].append(np.broadcast_to(foot, hip.shape))
        out["swing_foot"].append(swing)
        out["q"].append(q)
        out["step"].append(np.full(q.shape[0], i))
    res = {k: np.concatenate(v) for k, v in out.items()}
    res["footholds"] = np.array(feet)
    return res


def _terrain_profile(footholds):
    """Piecewise-flat ground: each foothold's level spans half-way to its neighbours."""
    fx, fy = footholds[:, 0], footholds[:, 1]
    edges = np.concatenate([[fx[0] - 0.5], 0.5 * (fx[1:] + fx[:-1]), [fx[-1] + 0.5]])
    x = np.repeat(edges, 2)[1:-1]
    y = np.repeat(fy, 2)
    return x, y


def animate_walk(path, params: ModelParams, xs, heights, actions: Action, *,
                 fps: int = DEFAULT_FPS, title: str = "", n_updates: int | None = None,
                 dpi: int = 80) -> Path:
    """Write a stick-figure GIF of the walk to ``path`` (matplotlib + PillowWriter)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    if fps < 1:
        raise ValueError(f"fps={fps}: must be >= 1")
    w = walk_world_trajectory(params, xs, heights, actions, n_updates)
    stride = max(1, int(round(1.0 / (fps * params.dt))))
    frames = np.arange(0, w["time"].size, stride)
    tx, ty = _terrain_profile(w["footholds"])
    fig, ax = plt.subplots(figsize=(8, 3.2))
    ax.fill_between(tx, ty, ty.min() - 0.2, color="0.85", step=None)
    ax.plot(tx, ty, color="0.3", lw=1)
    (legs,) = ax.plot([], [], "o-", color="C0", lw=2.5, ms=4)
    (hip_trace,) = ax.plot([], [], color="C1", lw=0.8, alpha=0.6)
    text = ax.text(0.01, 0.95, "", transform=ax.transAxes, va="top", fontsize=8)
    ax.set_aspect("equal")
    ax.set_ylim(ty.min() - 0.1, ty.max() + 1.2 * float(params.leg_length))
    ax.set_xlabel("x [m]")
    ax.set_ylabel("height [m]")
    ax.set_title(title or "Closed-loop compass-gait walk on sampled terrain", fontsize=9)
    span = 2.5 * float(params.leg_length)

    def draw(i):
        j = frames[i]
        sf, h, sw = w["stance_foot"][j], w["hip"][j], w["swing_foot"][j]
        legs.set_data([sf[0], h[0], sw[0]], [sf[1], h[1], sw[1]])
        hip_trace.set_data(w["hip"][: j + 1, 0], w["hip"][: j + 1, 1])
        ax.set_xlim(h[0] - 0.4 * span, h[0] + 0.6 * span)
        text.set_text(f"t = {w['time'][j]:.2f} s, step {int(w['step'][j]) + 1}")
        return legs, hip_trace, text

    draw(0)  # lay out with the first frame's ticks, so the x label is not cut off
    fig.tight_layout(pad=0.5)
    anim = FuncAnimation(fig, draw, frames=frames.size, blit=False)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    anim.save(tmp, writer=PillowWriter(fps=fps), dpi=dpi)
    plt.close(fig)
    tmp.replace(path)
    return path


def plot_state_trajectory(path, params: ModelParams, xs, heights=None, actions: Action = None,
                          *, title: str = "", n_updates: int | None = None) -> Path:
    """PNG: the Poincaré states X1..X4 (thesis units) per step, and — with ``actions`` — the
    continuous joint angles and rates over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xs = np.asarray(xs, np.float64)
    xt = thesis.state_thesis_units(xs)
    n_rows = 2 if actions is not None else 1
    fig, axes = plt.subplots(n_rows, 4, figsize=(12, 3.0 * n_rows), squeeze=False)
    labels = ("X1 [m]", "X2 [m]", "X3 [deg/s]", "X4 [deg/s]")
    for d in range(4):
        ax = axes[0, d]
        ax.plot(np.arange(xs.shape[0]), xt[:, d], ".-", ms=3)
        ax.set_xlabel("step")
        ax.set_ylabel(labels[d])
    if actions is not None:
        w = walk_world_trajectory(params, xs, heights, actions, n_updates)
        q = w["q"]
        names = ("theta1 [deg]", "theta2 - 180 [deg]", "theta1_dot [deg/s]",
                 "theta2_dot [deg/s]")
        vals = (np.rad2deg(q[:, 0]), np.rad2deg(q[:, 1] - np.pi), np.rad2deg(q[:, 2]),
                np.rad2deg(q[:, 3]))
        for d in range(4):
            ax = axes[1, d]
            ax.plot(w["time"], vals[d], lw=0.8)
            ax.set_xlabel("time [s]")
            ax.set_ylabel(names[d])
    fig.suptitle(title or "State trajectory of a closed-loop walk", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


__all__ = ["animate_walk", "plot_state_trajectory", "walk_world_trajectory"]
