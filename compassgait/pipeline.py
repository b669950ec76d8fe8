"""The continuous-model pipeline: a grid fitted where the closed-loop walker goes, policies
solved on that grid's interpolated (simplex) operator, each evaluated on the continuous model.

The thesis's pipeline bins every successor to the nearest Table 5.1 state and evaluates the
policy on that chain. On the continuous model the same policy falls within a few steps
(``docs/walking.md``). What walks is the recipe the discretisation study measured:

1. :func:`walked_states`: closed-loop walks of policies solved on a base grid (simplex
   lookups, recorded) give the states the walker visits;
2. :func:`compassgait.mdp.grid_fit.fit_walk_axes` meshes a tensor grid there (fine where
   the walks go, coarse out to every visited value);
3. :func:`solve_policies`: value iteration on the fitted grid's simplex operator
   (Kuhn-simplex barycentric successors; a successor off the grid counts as a fall in VI),
   one batched call for many weight triples (Eq. 6.1) or the robustness cost (Eq. 5.3);
4. :func:`compassgait.evaluate.evaluate_policy` with the closed loop on the continuous model
   and the successor-lookup chain.

:func:`fit_to_walks` runs 1-2; :func:`closed_loop_entry` and :func:`chain_entry` are the
record entries of ``reproduce``'s ``continuous`` section; :func:`fixed_action_policy` is the
"one action at every step" baseline.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np

from compassgait.closed_loop import run_closed_loop
from compassgait.control.base import check_controller
from compassgait.evaluate import EvaluationResult
from compassgait.mdp.costs import (
    check_tradeoff_weights,
    expected_cost,
    expected_cost_terms,
    robustness_cost,
    weighted_cost_bar,
)
from compassgait.mdp.grid import Grid
from compassgait.mdp.grid_fit import WALK_REFINE, fit_walk_axes
from compassgait.mdp.successors import Successors
from compassgait.mdp.value_iteration import operator_value_iteration
from compassgait.model.params import ModelParams
from compassgait.policy import Policy

SOLVE_BATCH = 8
"""Costs solved per :func:`operator_value_iteration` call in :func:`solve_policies` (bounds
the [B, S, A] Q held at once: 8 x 41,616 x 54 float64 = 144 MB)."""
SWEEP_MASS_BYTES = 1 << 30
"""Bound on the per-terrain entry masses [nnz, B] that :func:`solve_robustness_sweep` holds
at once (each terrain of a sweep has its own masses: 8 bytes per operator entry)."""


def _check_solve(succ, actions, batch_size) -> None:
    """The checks :func:`solve_policies` and :func:`solve_robustness_sweep` share."""
    if not isinstance(succ, Successors):
        raise ValueError("succ: expected compassgait.mdp.Successors (simulate_successors)")
    if batch_size is not None and int(batch_size) < 1:
        raise ValueError(f"batch_size={batch_size}: must be >= 1")
    n_act = check_controller(actions, "actions", stacked=True)
    if n_act != succ.shape[1]:
        raise ValueError(f"actions: {n_act} actions, but the successors hold {succ.shape[1]}")


def _solve(succ: Successors, actions, op, probs, cost_batch, info, *, rule: str, gamma: float,
           tol: float, batch_size: int) -> list[Policy]:
    """One :class:`~compassgait.policy.Policy` per entry of ``info``, solved ``batch_size``
    at a time on ``op``: ``cost_batch(lo, hi)`` gives the costs [hi - lo, S, A] of problems
    lo..hi-1, formed per batch (a sweep never holds every terrain's costs at once: 245 MB for
    12 terrains on the 47,312-state grid); probs [K] (shared) or [B, K] (one per problem)."""
    per_cost = np.ndim(probs) == 2
    out = []
    for lo in range(0, len(info), int(batch_size)):
        hi = min(lo + int(batch_size), len(info))
        pb = probs[lo:hi] if per_cost else probs
        r = operator_value_iteration(op, pb, cost_batch(lo, hi), gamma=gamma, tol=tol)
        for b in range(hi - lo):
            out.append(Policy(policy=jnp.asarray(r.policy[b], jnp.int32), values=r.values[b],
                              q=r.q[b], grid=succ.grid, actions=actions,
                              heights=jnp.asarray(succ.heights),
                              probs=pb[b] if per_cost else probs, interpolation=rule,
                              table_spec_hash=succ.spec_hash,
                              info=_json({**info[lo + b], "gamma": gamma,
                                          "iterations": int(np.asarray(r.iterations)[b])})))
        del r
    return out


def solve_policies(succ: Successors, actions, probs, *, weights=None, robustness: bool = False,
                   rule: str = "simplex", gamma: float = 0.9, tol: float = 1e-10,
                   operator=None, table=None, batch_size: int = SOLVE_BATCH) -> list[Policy]:
    """Value iteration on the ``rule`` operator of ``succ`` (successors off the grid count as
    falls) for each weight triple of ``weights`` [B, 3] (Eq. 6.1), then the robustness cost
    (Eq. 5.3) if ``robustness``; ``actions``: the stacked action set [A] the successors were
    simulated with; probs [K] over ``succ.heights``. Returns one
    :class:`~compassgait.policy.Policy` per cost (weights first), with Q [S, A], looked up
    with ``rule``. ``operator``: ``succ.operator(rule, "stop")`` and ``table``:
    ``succ.table("stop")``, when the caller has them (a sweep then builds neither again)."""
    _check_solve(succ, actions, batch_size)
    w = np.zeros((0, 3)) if weights is None else check_tradeoff_weights(weights)
    if w.shape[0] == 0 and not robustness:
        raise ValueError("solve_policies: give weights [B, 3] and/or robustness=True")
    p = jnp.asarray(probs, jnp.float64)
    if p.shape != np.shape(succ.heights):
        raise ValueError(f"probs: expected [K] = [{np.size(succ.heights)}] like the "
                         f"successors' heights, got {p.shape}")
    table = succ.table("stop") if table is None else table
    op = succ.operator(rule, "stop") if operator is None else operator
    terms = expected_cost_terms(table, p)
    costs = [weighted_cost_bar(terms, jnp.asarray(t)) for t in w]
    info = [{"cost": "tradeoff", "weights": [float(v) for v in t]} for t in w]
    if robustness:
        costs.append(expected_cost(robustness_cost(table), p))
        info.append({"cost": "robustness"})
    return _solve(succ, actions, op, p, lambda lo, hi: jnp.stack(costs[lo:hi]), info,
                  rule=rule, gamma=gamma, tol=tol, batch_size=batch_size)


def solve_robustness_sweep(succ: Successors, actions, probs, *, rule: str = "simplex",
                           gamma: float = 0.9, tol: float = 1e-10, operator=None, table=None,
                           batch_size: int | None = None) -> list[Policy]:
    """The robustness policy (Eq. 5.3) for each terrain of a sweep, probs [B, K] over
    ``succ.heights`` (e.g. Fig. 5.6's roughness values): value iteration on the ``rule``
    operator of ``succ``, up to ``batch_size`` terrains per call sharing one pass over the
    operator per sweep (default: :data:`SOLVE_BATCH`, fewer where their entry masses would
    pass :data:`SWEEP_MASS_BYTES`). Policy b is the one :func:`solve_policies` gives for
    ``probs[b]`` alone (each problem stops at its own convergence). ``operator`` and
    ``table``: as in :func:`solve_policies`."""
    _check_solve(succ, actions, batch_size)
    p = jnp.asarray(probs, jnp.float64)
    if p.ndim != 2 or p.shape[1] != np.size(succ.heights) or p.shape[0] == 0:
        raise ValueError(f"probs: expected [B, K] with K = {np.size(succ.heights)} like the "
                         f"successors' heights, got {tuple(p.shape)}")
    table = succ.table("stop") if table is None else table
    op = succ.operator(rule, "stop") if operator is None else operator
    g = robustness_cost(table)
    if batch_size is None:
        batch_size = max(1, min(SOLVE_BATCH, SWEEP_MASS_BYTES // (8 * max(op.n_entries, 1))))
    return _solve(succ, actions, op, p,
                  lambda lo, hi: jnp.stack([expected_cost(g, pk) for pk in p[lo:hi]]),
                  [{"cost": "robustness"}] * p.shape[0], rule=rule, gamma=gamma, tol=tol,
                  batch_size=batch_size)


def _json(d: dict) -> str:
    return json.dumps(d, sort_keys=True)


def walked_states(key, policies, params: ModelParams, x0, *, n_walkers: int,
                  max_steps: int) -> tuple[np.ndarray, dict]:
    """The true states [M, 4] (SI) that ``n_walkers`` closed-loop walks of each policy visit
    (no distance target, at most ``max_steps`` steps; a state off the policy's grid stops the
    walk), and counts {"walkers", "falls", "grid_exits", "steps"} over all of them.
    Policy i walks with ``fold_in(key, i)``."""
    if not policies:
        raise ValueError("policies: give at least one Policy")
    xs, n = [], {"walkers": 0, "falls": 0, "grid_exits": 0, "steps": 0}
    for i, pol in enumerate(policies):
        res_cl = run_closed_loop(jax.random.fold_in(key, i), params, pol.grid, pol.actions,
                                 pol, x0, pol.probs, int(n_walkers), heights=pol.heights,
                                 target_m=float("inf"), max_steps=int(max_steps),
                                 off_grid="stop", record=True)
        st, rec = res_cl.stats, res_cl.records
        xs.append(np.asarray(rec.x)[np.asarray(rec.active)])
        n["walkers"] += int(n_walkers)
        n["falls"] += int(np.sum(np.asarray(st.fell)))
        n["grid_exits"] += int(np.sum(np.asarray(st.left_grid)))
        n["steps"] += int(np.sum(np.asarray(rec.active)))
        del rec, res_cl
    return np.concatenate(xs), n


def fit_to_walks(key, policies, params: ModelParams, x0, heights, *, n_walkers: int,
                 max_steps: int, base: Grid | None = None, refine=WALK_REFINE,
                 coverage: float = 0.999, margin=None) -> tuple[Grid, dict]:
    """(grid, info): :func:`walked_states` of ``policies`` (solved on a base grid), then
    :func:`~compassgait.mdp.grid_fit.fit_walk_axes` to them (``base``: the spacing source,
    default Table 5.1; ``refine``, ``coverage``, ``margin`` as there). ``info``: the walks'
    counts and the fitted grid's shape and size."""
    x, n = walked_states(key, policies, params, x0, n_walkers=n_walkers, max_steps=max_steps)
    g = fit_walk_axes(x, x0, heights, base=base, refine=refine, coverage=coverage,
                      margin=margin)
    return g, {**n, "visited_states": int(x.shape[0]), "shape": list(g.shape),
               "states": int(g.n_states)}


def fixed_action_policy(grid: Grid, actions, action: int, heights, probs) -> Policy:
    """The policy that takes action ``action`` of ``actions`` [A] at every state (no Q,
    nearest lookup): walked with ``off_grid="nearest"`` it is defined everywhere."""
    n_act = check_controller(actions, "actions", stacked=True)
    if not 0 <= int(action) < n_act:
        raise ValueError(f"action={action}: must lie in [0, {n_act})")
    s = grid.n_states
    return Policy(policy=jnp.full((s,), int(action), jnp.int32), values=jnp.zeros(s), q=None,
                  grid=grid, actions=actions, heights=jnp.asarray(heights, jnp.float64),
                  probs=jnp.asarray(probs, jnp.float64), interpolation="nearest",
                  info=_json({"cost": "fixed_action", "action": int(action)}))


def _num(v):
    return None if v is None or not np.isfinite(v) else float(v)


def closed_loop_entry(r: EvaluationResult) -> dict:
    """The record's closed-loop entry C of one evaluation: walkers, completed_1km, falls,
    grid_exits (walkers that left the grid's box: with ``off_grid="nearest"`` they walk on,
    counted from ``extra["off_box"]``; else walks that ended there), steps, speed_mps, sct_3g,
    mfpt_steps (None if infinite), mfpt_ci95 [lo, hi] (None for an infinite end),
    mfpt_method; with the off-box count also off_box_step_fraction."""
    ob = r.extra.get("off_box")
    out = {"walkers": r.walkers, "completed_1km": r.completed_1km, "falls": r.falls,
           "grid_exits": r.grid_exits if ob is None else int(ob["walkers"]),
           "steps": r.steps, "speed_mps": _num(r.speed_mps), "sct_3g": _num(r.sct_3g),
           "mfpt_steps": _num(r.mfpt_steps),
           "mfpt_ci95": [_num(r.mfpt_ci95[0]), _num(r.mfpt_ci95[1])],
           "mfpt_method": r.mfpt_method}
    if ob is not None:  # how much of the walking happened off the grid's box
        out["off_box_step_fraction"] = float(ob["step_fraction"])
    return out


def chain_entry(r: EvaluationResult) -> dict:
    """The record's chain entry of one evaluation: kind, speed_mps, sct_3g, mfpt_steps (the
    chain's QSD MFPT; None if infinite), completed_1km, and the QSD end mass per step split
    into falls and grid exits."""
    em = r.end_mass or {}
    fall = em.get("fall")
    exits = sum(v for k, v in em.items() if k != "fall") if em else None
    return {"kind": r.kind, "speed_mps": _num(r.speed_mps), "sct_3g": _num(r.sct_3g),
            "mfpt_steps": _num(r.mfpt_steps), "completed_1km": r.completed_1km,
            "end_mass_fall": _num(fall), "end_mass_grid_exit": _num(exits)}


__all__ = ["SOLVE_BATCH", "SWEEP_MASS_BYTES", "chain_entry", "closed_loop_entry", "fit_to_walks",
           "fixed_action_policy", "solve_policies", "solve_robustness_sweep",
           "walked_states"]
