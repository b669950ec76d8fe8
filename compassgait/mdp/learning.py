"""Learning on the trajectory: the thesis's asynchronous value iteration (Fig. 5.4) and the
chapter-6 learning loop with its 10 x 1 km stopping rule.

Both update only the visited state with its greedy backup (:func:`on_trajectory_backup`), take
the greedy action, sample the terrain and, after a fall, restart by one rule
(:func:`restart_state`: a given start state, or a uniformly random grid state). Synchronous VI
is :mod:`compassgait.mdp.value_iteration`.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from compassgait import thesis
from compassgait.mdp.costs import (
    check_tradeoff_weights,
    expected_cost,
    expected_cost_terms,
    weighted_cost_bar,
)
from compassgait.mdp.grid import FALL_STATE
from compassgait.mdp.mfpt import mfpt
from compassgait.mdp.table import TransitionTable
from compassgait.mdp.value_iteration import GAMMA, bellman_q, check_vi_inputs
from compassgait.mdp.walk import KM_M
from compassgait.metrics import sct_mass_kg
from compassgait.model.params import ModelParams

KM_WALKS_REQUIRED = 10
"""Consecutive 1 km walks the learning loop's stopping rule requires."""
KM_REL_TOL = 0.05
"""Largest relative deviation of each walk's speed and SCT from the ten-walk mean."""


def restart_state(key, n_states: int, start_state=0):
    """Where a walker restarts after a fall: grid state ``start_state`` if it is > 0, else a
    uniformly random grid state in [1, n_states - 1] (int32 scalar; traceable)."""
    rand = jax.random.randint(key, (), 1, n_states, dtype=jnp.int32)
    return jnp.where(jnp.asarray(start_state) > 0, start_state, rand).astype(jnp.int32)


class AsyncVIResult(eqx.Module):
    """Result of :func:`async_value_iteration` (R = n_steps // record_every records).

    values [S], policy [S]: after the last step (policy = greedy w.r.t. values).
    curve_steps [R]: steps done at each record; curve_falls [R]: cumulative falls;
    curve_residual [R]: max_s |(T V)(s) - V(s)| (Bellman residual of the current V);
    curve_value [R]: mean of V over the grid states; curve_policy [R, S] greedy policies
    (None unless ``record_policies``).
    """

    values: jnp.ndarray
    policy: jnp.ndarray
    curve_steps: jnp.ndarray
    curve_falls: jnp.ndarray
    curve_residual: jnp.ndarray
    curve_value: jnp.ndarray
    curve_policy: jnp.ndarray | None


# --- Synchronous VI -----------------------------------------------------------------------



def on_trajectory_backup(key, values, s, next_index, cost_bar, probs, logp, gamma):
    """One step of the thesis's on-trajectory learning at state ``s``: back up V(s) with the
    greedy action's value, take that action, sample the terrain (``key``).

    Returns (values, action, height index, next state, fell).
    """
    q_s = cost_bar[s] + gamma * (values[next_index[s]] @ probs)
    a = jnp.argmin(q_s)
    values = values.at[s].set(q_s[a])
    h = jax.random.categorical(key, logp)
    s_next = next_index[s, a, h]
    return values, a, h, s_next, s_next == FALL_STATE


@functools.partial(jax.jit, static_argnames=("n_records", "record_every", "record_policies"))
def _async_core(key, next_index, cost, probs, gamma, start_state, values0, n_records,
                record_every, record_policies):
    n_states = next_index.shape[0]
    cost_bar = expected_cost(cost, probs)
    logp = jnp.log(probs)

    def restart(k):
        return restart_state(k, n_states, start_state)

    def one_step(c, t):
        v, s, falls, k = c
        k, k_terrain, k_restart = jax.random.split(k, 3)
        v, a, h, s_next, fell = on_trajectory_backup(k_terrain, v, s, next_index, cost_bar,
                                                     probs, logp, gamma)
        s_next = jnp.where(fell, restart(k_restart), s_next)
        return (v, s_next, falls + fell.astype(jnp.int32), k), None

    def record(c, _):
        c, _ = jax.lax.scan(one_step, c, None, length=record_every)
        v = c[0]
        q = bellman_q(next_index, cost_bar, probs, v, gamma)
        tv = jnp.min(q, axis=1)
        pol = jnp.argmin(q, axis=1).astype(jnp.int32)
        out = (c[2], jnp.max(jnp.abs(tv - v)), jnp.mean(v[1:]),
               pol if record_policies else jnp.zeros((), jnp.int32))
        return c, out

    k0, key = jax.random.split(key)
    c0 = (values0, restart(k0), jnp.zeros((), jnp.int32), key)
    c, (falls, res, vmean, pols) = jax.lax.scan(record, c0, None, length=n_records)
    q = bellman_q(next_index, cost_bar, probs, c[0], gamma)
    steps = (jnp.arange(n_records, dtype=jnp.int32) + 1) * record_every
    return AsyncVIResult(values=c[0], policy=jnp.argmin(q, axis=1).astype(jnp.int32),
                         curve_steps=steps, curve_falls=falls, curve_residual=res,
                         curve_value=vmean, curve_policy=pols if record_policies else None)


def async_value_iteration(key, table: TransitionTable, probs, cost, n_steps: int, *,
                          gamma=GAMMA, start_state: int | None = None,
                          record_every: int = 1000, values0=None,
                          record_policies: bool = False) -> AsyncVIResult:
    """The thesis's on-trajectory asynchronous value iteration (Fig. 5.4), with a learning curve.

    Each step at the current state s: Q(s, .) by Eq. 5.1 with the current V; V(s) <- min Q;
    take the greedy action; sample a terrain height from ``probs``; move to the binned
    successor. After a fall the walker restarts at ``start_state`` (a grid index 1..N) or, if
    None, at a uniformly random grid state (as in chapter 6). ``n_steps`` must be a multiple
    of ``record_every``; every ``record_every`` steps the curve records cumulative falls, the
    Bellman residual of V, the mean value and (``record_policies``) the greedy policy, so that
    e.g. the MFPT of the policy can be plotted against steps (the thesis's convergence check).
    """
    check_vi_inputs(table, probs, cost, gamma)
    if record_every < 1 or n_steps < record_every or n_steps % record_every:
        raise ValueError(f"n_steps={n_steps}, record_every={record_every}: n_steps must be a "
                         "positive multiple of record_every >= 1")
    n_grid = table.n_states - 1
    if start_state is not None and not 1 <= int(start_state) <= n_grid:
        raise ValueError(f"start_state={start_state}: must be a grid state index in "
                         f"[1, {n_grid}] (0 is the fall state) or None")
    dtype = jnp.result_type(jnp.asarray(cost).dtype, jnp.float32)
    v0 = (jnp.zeros(table.n_states, dtype) if values0 is None
          else jnp.asarray(values0, dtype))
    return _async_core(key, table.next_index, jnp.asarray(cost, dtype),
                       jnp.asarray(probs, dtype), jnp.asarray(gamma, dtype),
                       jnp.asarray(0 if start_state is None else int(start_state), jnp.int32),
                       v0, n_steps // record_every, int(record_every), bool(record_policies))


def _check_stop_rule(n_checks, rel_tol) -> None:
    if int(n_checks) < 2 or not 0 <= float(rel_tol) < 1:
        raise ValueError(f"n_checks={n_checks}, rel_tol={rel_tol}: need n_checks >= 2 and "
                         "0 <= rel_tol < 1")


def stable_window_end(values, n_checks: int = thesis.MFPT_STOP_CHECKS,
                      rel_tol: float = thesis.MFPT_STOP_REL_TOL) -> int:
    """Index of the first check at which the last ``n_checks`` values [R] are finite and vary
    by at most ``rel_tol`` of their smallest (the thesis's rule for Fig. 5.6, §5.4: "three
    successive MFPT computations ... varied by less than 5%"); -1 if no window does. A window
    with an infinite MFPT never qualifies: its spread is undefined."""
    v = np.asarray(values, np.float64)
    if v.ndim != 1:
        raise ValueError(f"values: expected a vector [R], got shape {v.shape}")
    _check_stop_rule(n_checks, rel_tol)
    n = int(n_checks)
    for i in range(n - 1, v.size):
        win = v[i - n + 1:i + 1]
        if np.all(np.isfinite(win)) and win.max() - win.min() <= float(rel_tol) * win.min():
            return i
    return -1


class ThesisStopResult(eqx.Module):
    """Result of :func:`async_vi_thesis_stop` (R: checks made, up to the stop).

    converged: the rule fired; stop_step: learning steps at the stop (the last check made if
    it never fired); mfpt_steps: the QSD MFPT of the greedy policy there; policy [S]: that
    policy; check_steps [R], check_mfpt [R]: every check made (MFPT in steps, inf: no fall).
    """

    converged: bool
    stop_step: int
    mfpt_steps: float
    policy: jnp.ndarray
    check_steps: np.ndarray
    check_mfpt: np.ndarray


def async_vi_thesis_stop(key, table: TransitionTable, probs, cost, max_steps: int, *,
                         check_every: int = thesis.MFPT_CHECK_EVERY_STEPS,
                         n_checks: int = thesis.MFPT_STOP_CHECKS,
                         rel_tol: float = thesis.MFPT_STOP_REL_TOL, gamma=GAMMA,
                         start_state: int | None = None) -> ThesisStopResult:
    """On-trajectory asynchronous VI stopped by the thesis's rule for Fig. 5.6 (§5.4).

    Learns as :func:`async_value_iteration`; every ``check_every`` steps the greedy policy's
    QSD MFPT (:func:`compassgait.mdp.mfpt.mfpt`) is computed, and learning stops at the first
    check where the last ``n_checks`` MFPTs vary by at most ``rel_tol``
    (:func:`stable_window_end`), or after ``max_steps`` (rounded down to a multiple of
    ``check_every``). The learning run is one scan to ``max_steps``; checks past the stop are
    not computed, and the policy at a check does not depend on the steps after it, so the
    result is the same as stopping the learning there.
    """
    if int(check_every) < 1 or int(max_steps) < int(check_every):
        raise ValueError(f"max_steps={max_steps}, check_every={check_every}: need "
                         "check_every >= 1 and max_steps >= check_every")
    n_steps = int(max_steps) // int(check_every) * int(check_every)
    _check_stop_rule(n_checks, rel_tol)  # before the learning run
    a = async_value_iteration(key, table, probs, cost, n_steps, gamma=gamma,
                              start_state=start_state, record_every=int(check_every),
                              record_policies=True)
    steps = np.asarray(a.curve_steps)
    pols = a.curve_policy
    vals: list[float] = []
    stop = -1
    for i in range(steps.size):
        vals.append(float(mfpt(table, probs, pols[i]).mfpt))
        if stable_window_end(vals[-int(n_checks):], n_checks, rel_tol) >= 0:
            stop = i
            break
    last = stop if stop >= 0 else steps.size - 1
    return ThesisStopResult(converged=stop >= 0, stop_step=int(steps[last]),
                            mfpt_steps=vals[last], policy=pols[last],
                            check_steps=steps[:last + 1], check_mfpt=np.asarray(vals))


class KmRule(eqx.Module):
    """State of the 10 x 1 km stopping rule: ring buffers of the last N finished walks.

    speed [N] (m/s) and sct [N] (E / (M g D), total mass) of the walks; streak: consecutive
    walks without a fall in between (int32); pos: next ring slot (int32).
    """

    speed: jnp.ndarray
    sct: jnp.ndarray
    streak: jnp.ndarray
    pos: jnp.ndarray


def km_rule_init(n_required: int = KM_WALKS_REQUIRED, dtype=jnp.float64) -> KmRule:
    """Empty stopping-rule state: ring buffers of the last ``n_required`` km walks."""
    return KmRule(speed=jnp.zeros(n_required, dtype), sct=jnp.zeros(n_required, dtype),
                  streak=jnp.zeros((), jnp.int32), pos=jnp.zeros((), jnp.int32))


def km_rule_update(state: KmRule, speed, sct, fell_since_last, rel_tol=KM_REL_TOL):
    """Record one finished 1 km walk; returns (new state, stop).

    ``fell_since_last``: a fall happened since the previous km walk (the streak restarts at
    this walk). Stop when the last N walks (N = buffer length) are consecutive and each
    walk's speed and SCT lies within ``rel_tol`` of the N-walk mean (the thesis's "ten
    consecutive 1 km walks ... did not deviate by more than 5 %").
    """
    n = state.speed.shape[0]
    streak = jnp.where(fell_since_last, 1, state.streak + 1)
    pos = state.pos
    sp = state.speed.at[pos].set(speed)
    sc = state.sct.at[pos].set(sct)

    def within(v):
        m = jnp.mean(v)
        return jnp.all(jnp.abs(v - m) <= rel_tol * jnp.abs(m))

    stop = (streak >= n) & within(sp) & within(sc)
    return KmRule(speed=sp, sct=sc, streak=streak, pos=(pos + 1) % n), stop


def km_rule_first_stop(speeds, scts, fell_before, n_required: int = KM_WALKS_REQUIRED,
                       rel_tol=KM_REL_TOL) -> int:
    """Index of the km walk at which the stopping rule first fires (-1 if never), for a
    sequence of km walks (speeds [R], scts [R], fell_before [R] bool). Uses
    :func:`km_rule_update`, the same code as the learning loop."""
    speeds = jnp.asarray(speeds, jnp.float64)
    if np.shape(scts) != speeds.shape or np.shape(fell_before) != speeds.shape:
        raise ValueError(f"speeds, scts, fell_before: expected equal shapes [R], got "
                         f"{speeds.shape}, {np.shape(scts)}, {np.shape(fell_before)}")

    def body(st, xs):
        st, stop = km_rule_update(st, xs[0], xs[1], xs[2], rel_tol)
        return st, stop

    _, stops = jax.lax.scan(body, km_rule_init(n_required, speeds.dtype),
                            (speeds, jnp.asarray(scts, speeds.dtype),
                             jnp.asarray(fell_before, bool)))
    stops = np.asarray(stops)
    return int(np.argmax(stops)) if stops.any() else -1


class LearnResult(eqx.Module):
    """Result of :func:`learn_on_trajectory`.

    values [S], policy [S] (greedy w.r.t. values); steps, falls: learning steps and falls
    taken; km_speed [R], km_sct [R] (6 kg SCT), km_fell_before [R]: the finished 1 km walks
    (only the first ``n_km`` entries are filled, R = ``max_km``); converged: the stopping
    rule fired (False = ``max_steps`` reached).
    """

    values: jnp.ndarray
    policy: jnp.ndarray
    steps: jnp.ndarray
    falls: jnp.ndarray
    km_speed: jnp.ndarray
    km_sct: jnp.ndarray
    km_fell_before: jnp.ndarray
    n_km: jnp.ndarray
    converged: jnp.ndarray


class LearnCarry(eqx.Module):
    """Loop state of :func:`learn_on_trajectory` (one walker learning on the chain).

    key: PRNG key; v [S]: values; t: steps taken; falls: falls so far; s: current state index;
    d [m], e [J], tm [s]: distance, energy, time since the last restart or finished walk;
    fell_since: a fall happened since the last finished walk; rule: the stopping rule;
    stop: the rule fired; km_speed [R], km_sct [R], km_fell [R]: finished walks (R = max_km);
    n_km: finished walks so far.
    """

    key: jnp.ndarray
    v: jnp.ndarray
    t: jnp.ndarray
    falls: jnp.ndarray
    s: jnp.ndarray
    d: jnp.ndarray
    e: jnp.ndarray
    tm: jnp.ndarray
    fell_since: jnp.ndarray
    rule: KmRule
    stop: jnp.ndarray
    km_speed: jnp.ndarray
    km_sct: jnp.ndarray
    km_fell: jnp.ndarray
    n_km: jnp.ndarray


@functools.partial(jax.jit, static_argnames=("max_steps", "max_km", "n_required"))
def _learn_jit(key, next_index, distance, duration, energy, cost_bar, probs, gamma, mg,
               km_m, rel_tol, max_steps, max_km, n_required):
    n_states = next_index.shape[0]
    logp = jnp.log(probs)
    dtype = cost_bar.dtype

    def restart(k):
        return restart_state(k, n_states)

    def cond(c):
        return (c.t < max_steps) & ~c.stop

    def body(c):
        k, k_h, k_r = jax.random.split(c.key, 3)
        s = c.s
        v, a, h, s_next, fell = on_trajectory_backup(k_h, c.v, s, next_index, cost_bar,
                                                     probs, logp, gamma)
        d = c.d + jnp.where(fell, 0.0, distance[s, a, h])
        e = c.e + jnp.where(fell, 0.0, energy[s, a, h])
        t = c.tm + jnp.where(fell, 0.0, duration[s, a, h])
        km_done = ~fell & (d >= km_m)
        spd = d / jnp.where(t > 0, t, 1.0)
        sct = e / (mg * jnp.where(d > 0, d, 1.0))
        rule, stop = km_rule_update(c.rule, spd, sct, c.fell_since, rel_tol)
        rule = jax.tree_util.tree_map(lambda a_, b_: jnp.where(km_done, a_, b_), rule,
                                      c.rule)
        slot = jnp.where(km_done & (c.n_km < max_km), c.n_km, max_km)
        reset = fell | km_done
        return LearnCarry(
            key=k, v=v, t=c.t + 1, falls=c.falls + fell.astype(jnp.int32),
            s=jnp.where(fell, restart(k_r), s_next).astype(jnp.int32),
            d=jnp.where(reset, 0.0, d), e=jnp.where(reset, 0.0, e),
            tm=jnp.where(reset, 0.0, t),
            fell_since=jnp.where(fell, True, jnp.where(km_done, False, c.fell_since)),
            rule=rule, stop=km_done & stop,
            km_speed=c.km_speed.at[slot].set(spd, mode="drop"),
            km_sct=c.km_sct.at[slot].set(sct, mode="drop"),
            km_fell=c.km_fell.at[slot].set(c.fell_since, mode="drop"),
            n_km=c.n_km + km_done.astype(jnp.int32))

    k0, key = jax.random.split(key)
    zero = jnp.zeros((), dtype)
    c0 = LearnCarry(key=key, v=jnp.zeros(n_states, dtype), t=jnp.zeros((), jnp.int32),
                    falls=jnp.zeros((), jnp.int32), s=restart(k0), d=zero, e=zero, tm=zero,
                    fell_since=jnp.asarray(True), rule=km_rule_init(n_required, dtype),
                    stop=jnp.asarray(False), km_speed=jnp.zeros(max_km, dtype),
                    km_sct=jnp.zeros(max_km, dtype), km_fell=jnp.zeros(max_km, bool),
                    n_km=jnp.zeros((), jnp.int32))
    c = jax.lax.while_loop(cond, body, c0)
    q = bellman_q(next_index, cost_bar, probs, c.v, gamma)
    return LearnResult(values=c.v, policy=jnp.argmin(q, axis=1).astype(jnp.int32),
                       steps=c.t, falls=c.falls, km_speed=c.km_speed,
                       km_sct=c.km_sct, km_fell_before=c.km_fell, n_km=c.n_km,
                       converged=c.stop)


def learn_on_trajectory(key, table: TransitionTable, probs, weights=thesis.TRADEOFF_WEIGHTS,
                        *, max_steps: int = 2_000_000, params: ModelParams | None = None,
                        gamma=GAMMA, km_m: float = KM_M,
                        n_required: int = KM_WALKS_REQUIRED, rel_tol: float = KM_REL_TOL,
                        max_km: int = 1000) -> LearnResult:
    """The thesis's chapter-6 learning loop on the chain, with its stopping rule.

    From a random grid state, each step backs up V at the current state (Eq. 5.1 with the
    Eq. 6.1 cost for ``weights``), takes the greedy action, samples a height from ``probs``
    and moves; a fall restarts at a random grid state. Distance, energy and time accumulate
    since the last restart or finished walk; each ``km_m`` metres is one finished walk
    (speed D/t, SCT E/(M g D), M = total mass). Learning stops when ``n_required``
    consecutive walks (no fall in between) each lie within ``rel_tol`` of their mean speed
    and SCT, or after ``max_steps`` steps.
    """
    w = check_tradeoff_weights(weights)[0]
    if int(max_steps) < 1 or int(max_km) < 1 or int(n_required) < 1:
        raise ValueError(f"max_steps={max_steps}, max_km={max_km}, n_required={n_required}: "
                         "must be >= 1")
    if not km_m > 0:
        raise ValueError(f"km_m={km_m}: walk length must be > 0 m")
    params = ModelParams() if params is None else params
    probs = jnp.asarray(probs)
    cost_bar = weighted_cost_bar(expected_cost_terms(table, probs), w)
    return _learn_jit(key, table.next_index, table.distance, table.duration, table.energy,
                      cost_bar, probs, float(gamma),
                      float(sct_mass_kg(params) * params.gravity), float(km_m), float(rel_tol),
                      int(max_steps), int(max_km), int(n_required))


__all__ = [
    "AsyncVIResult", "KM_REL_TOL", "KM_WALKS_REQUIRED", "KmRule", "LearnCarry", "LearnResult",
    "ThesisStopResult", "async_value_iteration", "async_vi_thesis_stop", "km_rule_first_stop",
    "km_rule_init", "km_rule_update", "learn_on_trajectory", "on_trajectory_backup",
    "restart_state", "stable_window_end",
]
