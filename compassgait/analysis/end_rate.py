"""The closed loop's end rate by conditional Monte Carlo (each step's end probability, not its
0/1 outcome).

A closed-loop walk (:func:`compassgait.closed_loop.closed_loop_walks`) takes on-grid steps
from true states x_1, x_2, ... with actions a_1, a_2, ...; step i ends the walk (a fall, or a
successor outside the grid, where the walker stops) with probability

    h_i = sum_k p_k [fallen or off the grid](x_i, a_i, height_k),

which is known given (x_i, a_i): simulate the step at every height. Counting the ends gives
the censored MLE of the MFPT, N / ends over N on-grid steps, whose error is that of a Poisson
count (28 ends: about +-40 % at 95 %). The sum of the h_i has the same mean as the count
(the ends' compensator: E[ends] = E[sum_i h_i] for walks that stop at their first end), but
not the variance of the coin flips: the Rao-Blackwellised (conditional Monte Carlo) estimate

    rate = sum_i h_i / N,        MFPT = 1 / rate

is what the counted MLE estimates, with the error left by where the walkers went. Its 95 %
interval comes from the walkers as independent units (the ratio estimator's delta-method
standard error), so the serial correlation of one walker's steps is accounted for.

The per-side split (``x3_below``, ...: the keys of
:func:`compassgait.mdp.successor_chain.exit_mass`, a successor outside on two sides counting
on both) is the chain's exit mass per step measured on the walker: it resolves ends the walks
are far too short to count (e.g. 1 in 10^6 steps).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from compassgait.mdp.build import simulate_chunk
from compassgait.mdp.grid import FALL_STATE, Grid
from compassgait.mdp.interpolation import check_rule, state_weights

END_BLOCK = 8192
"""Recorded steps simulated per compiled block (x K heights each; one compile, bounded
memory)."""
Z_95 = 1.959963984540054
"""Two-sided 95 % normal quantile."""


SIDES = tuple(f"x{d + 1}_{s}" for d in range(4) for s in ("below", "above"))
"""The per-side keys (those of :func:`compassgait.mdp.successor_chain.exit_mass`)."""


@functools.partial(jax.jit, static_argnames=("rule", "devices"))
def _block(params, heights, actions, grid, states, action_idx, rule, devices):
    """[B, 4], [B] -> (fallen [B, K], on_grid [B, K], next_state [B, K, 4])."""

    out = simulate_chunk(params, heights, actions, states, action_idx, devices=devices)
    xn = out["next_state"]
    idx = jax.vmap(jax.vmap(lambda x: state_weights(grid, x, rule)[0][0]))(xn)
    return out["fallen"], idx != FALL_STATE, xn


def step_end_probabilities(params, grid: Grid, actions, states, action_idx, probs, heights, *,
                           rule: str = "simplex", devices=None) -> dict:
    """Each step's end probability: states [M, 4] (SI, true closed-loop states on the grid),
    action_idx [M] (the action taken), probs [K] over ``heights`` [K] (m).

    ``rule`` is the closed loop's interpolation (it decides which successors are on the grid,
    exactly as the walker does). Returns {"end": [M] (fall or off the grid), "fall": [M],
    "x1_below": [M], ..., "x4_above": [M]} (the sides: successors not fallen beyond the axis's
    first value, or at or beyond its last, the binning's half-open box).
    """

    check_rule(rule)
    x = np.asarray(states, np.float64)
    a = np.asarray(action_idx)
    if x.ndim != 2 or x.shape[1] != 4:
        raise ValueError(f"states: expected [M, 4], got shape {x.shape}")
    if a.shape != (x.shape[0],):
        raise ValueError(f"action_idx: expected [M] = [{x.shape[0]}], got shape {a.shape}")
    n_act = int(np.shape(actions.alpha_des)[0])
    if a.size and not (np.all(a >= 0) and np.all(a < n_act)):
        raise ValueError(f"action_idx: each must lie in [0, {n_act - 1}]")
    h = np.asarray(heights, np.float64)
    p = np.asarray(probs, np.float64)
    if h.ndim != 1 or p.shape != h.shape:
        raise ValueError(f"probs: expected [K] = [{h.size}] like heights, got {p.shape}")
    devices = tuple(jax.devices() if devices is None else devices)
    m = x.shape[0]
    out = {name: np.zeros(m) for name in ("end", "fall") + SIDES}
    block = -(-min(END_BLOCK, max(m, 1)) // len(devices)) * len(devices)
    axes = [np.asarray(ax, np.float64) for ax in grid.axes]
    h_dev = jnp.asarray(h)
    for lo in range(0, m, block):
        hi = min(lo + block, m)
        xs = np.zeros((block, 4))
        acs = np.zeros(block, np.int32)
        xs[: hi - lo], acs[: hi - lo] = x[lo:hi], a[lo:hi]
        xs[hi - lo:] = x[lo]  # padding: a real state, results dropped
        fl, on, xn = (np.asarray(v)[: hi - lo] for v in _block(
            params, h_dev, actions, grid, jnp.asarray(xs), jnp.asarray(acs), rule, devices))
        out["end"][lo:hi] = (fl | ~on) @ p
        out["fall"][lo:hi] = fl @ p
        for d, ax in enumerate(axes):
            out[f"x{d + 1}_below"][lo:hi] = (~fl & (xn[..., d] < ax[0])) @ p
            out[f"x{d + 1}_above"][lo:hi] = (~fl & (xn[..., d] >= ax[-1])) @ p
    return out


def ratio_interval(numerators, denominators, z: float = Z_95) -> tuple[float, float, float]:
    """(R, lo, hi) of the ratio estimator R = sum(numerators) / sum(denominators) over
    independent units [W], with the delta-method standard error
    sqrt(sum (n_w - R d_w)^2 / (W (W - 1))) / mean(d) and R +- z se (lo clipped at 0)."""
    nu = np.asarray(numerators, np.float64).ravel()
    de = np.asarray(denominators, np.float64).ravel()
    if nu.shape != de.shape or nu.size < 2:
        raise ValueError(f"numerators, denominators: expected two [W] with W >= 2, got "
                         f"{nu.shape} and {de.shape}")
    if np.sum(de) <= 0:
        raise ValueError("denominators: their sum must be > 0")
    r = float(nu.sum() / de.sum())
    w = nu.size
    se = float(np.sqrt(np.sum((nu - r * de) ** 2) / (w * (w - 1))) / de.mean())
    return r, max(0.0, r - z * se), r + z * se


def poisson_mfpt_interval(steps: float, ends: int) -> tuple[float, float]:
    """Exact (Garwood) 95 % interval of steps / rate for ``ends`` counted in ``steps``
    (hi = inf for 0 ends): the counted MLE's uncertainty."""
    from scipy.stats import chi2

    lo_rate = 0.0 if ends == 0 else chi2.ppf(0.025, 2 * ends) / 2.0
    hi_rate = chi2.ppf(0.975, 2 * ends + 2) / 2.0
    return float(steps / hi_rate), (float(steps / lo_rate) if lo_rate > 0 else float("inf"))


def closed_loop_end_rate(params, grid: Grid, actions, record, probs, heights, *,
                         rule: str = "simplex", stats=None, devices=None) -> dict:
    """Conditional Monte Carlo of the end rate of recorded closed-loop walks (module doc).

    ``record``: the :class:`compassgait.closed_loop.WalkRecord` [W, T] of walks with the same
    ``grid``, ``actions``, ``rule`` and height distribution (``probs`` [K] over ``heights``).
    Its active steps from states on the grid are the walkers' on-grid steps (a walker that
    left the grid has one more active step, at its off-grid state: not a step of the chain).

    Returns {"n_walkers", "steps_on_grid", "end_sum" (sum_i h_i: the expected number of ends),
    "rate_per_step", "rate_95" [lo, hi], "mfpt", "mfpt_95" [lo, hi] (steps, 1 / rate),
    "per_step" {"fall", "x1_below", ..., "x4_above"} (per on-grid step)}; with the walks'
    ``stats`` (:class:`compassgait.mdp.walk.WalkStats` [W]) also the counted estimate on the
    same steps: "ends_counted" (falls + grid exits), "mfpt_counted" (steps_on_grid / ends,
    the chain's convention: the step into the fall or off the grid is the last step) and its
    exact Poisson "mfpt_counted_95".
    """

    x = np.asarray(record.x, np.float64)
    act = np.asarray(record.active, bool)
    if x.ndim != 3 or x.shape[2] != 4 or act.shape != x.shape[:2]:
        raise ValueError(f"record: expected x [W, T, 4] and active [W, T], got {x.shape} and "
                         f"{act.shape}")
    n_w = x.shape[0]
    if n_w < 2:
        raise ValueError(f"record: expected at least 2 walkers (the interval needs them), got "
                         f"{n_w}")
    on = np.asarray(jax.vmap(lambda s: state_weights(grid, s, rule)[0][0])(
        jnp.asarray(x.reshape(-1, 4)))).reshape(act.shape) != FALL_STATE
    sel = act & on
    walker = np.broadcast_to(np.arange(n_w)[:, None], act.shape)[sel]
    p = step_end_probabilities(params, grid, actions, x[sel], np.asarray(record.action)[sel],
                               probs, heights, rule=rule, devices=devices)
    n_steps = np.bincount(walker, minlength=n_w).astype(np.float64)
    h_sum = np.bincount(walker, weights=p["end"], minlength=n_w)
    n = float(n_steps.sum())
    if n == 0:
        raise ValueError("record: no active step on the grid")
    r, lo, hi = ratio_interval(h_sum, n_steps)
    counted = {}
    if stats is not None:
        ends = int(np.sum(np.asarray(stats.fell)) + np.sum(np.asarray(stats.left_grid)))
        counted = {"ends_counted": ends,
                   "mfpt_counted": n / ends if ends > 0 else float("inf"),
                   "mfpt_counted_95": list(poisson_mfpt_interval(n, ends))}
    return {
        "n_walkers": int(n_w), "steps_on_grid": int(n), "end_sum": float(h_sum.sum()),
        "rate_per_step": r, "rate_95": [lo, hi],
        "mfpt": 1.0 / r if r > 0 else float("inf"),
        "mfpt_95": [1.0 / hi if hi > 0 else float("inf"),
                    1.0 / lo if lo > 0 else float("inf")],
        "per_step": {k: float(np.sum(v) / n) for k, v in p.items() if k != "end"},
        **counted,
    }


__all__ = ["END_BLOCK", "SIDES", "closed_loop_end_rate", "poisson_mfpt_interval", "ratio_interval",
           "step_end_probabilities"]
