"""The thesis's chapter-6 pipeline, as the thesis ran it: nearest-bin transition tables of the
hierarchical action sets, one value iteration over many (W_R, W_E, W_S) triples (Eq. 6.1),
1 km walks of each policy on its own chain (a) and, for the thesis triple, on the continuous
model (b), and the operating points of Fig. 6.1.

:func:`tune_at_table_6_1` is the tuning phase (the Table 6.1 descent, ramped and flat, and the
single-step curves); :func:`sweep_action_set` runs one action set's table through the VI,
the walks and the operating points; :func:`grid_decides` measures where the grid decides
the answer (edge fractions, off-box fractions, closed loop minus chain under both off-grid
rules); :func:`learn_and_walk` is the thesis's on-trajectory learning loop with the walks of
its policy. Every walk and chain MFPT is :func:`compassgait.evaluate.evaluate_policy`'s
(a tensor chain, a closed loop). ``compassgait.experiments.ch6_walking`` is these calls plus
its figures; the continuous-model pipeline beside it is :mod:`compassgait.pipeline`.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from compassgait import terrain, thesis
from compassgait.analysis.walks import (
    POINT_TOL,
    edge_fractions,
    kmeans_points,
    off_box_fractions,
    operating_points,
    representative,
    successor_counts,
)
from compassgait.closed_loop import OFF_GRID_MODES
from compassgait.control.heuristic import FLAT_KD_SI, FLAT_KP_SI
from compassgait.evaluate import Chain, ClosedLoop, EvaluationResult, evaluate_policy
from compassgait.mdp.learning import learn_on_trajectory
from compassgait.mdp.operator import TransitionOperator
from compassgait.mdp.table import TransitionTable
from compassgait.mdp.value_iteration import solve_weights
from compassgait.model.params import ModelParams
from compassgait.optimize.tuner import descend, evaluate_bounds
from compassgait.policy import Policy, policy_from_result

CHAIN_KEY_BASE, CLOSED_LOOP_KEY, SWEEP_KEY_BASE, POINT_KEY_BASE = 100, 7, 200, 400
"""PRNG seeds of the walks: chain walks of triple b use ``PRNGKey(100 + b)``, the thesis
triple's closed loop ``PRNGKey(7)``, the per-triple closed-loop sweep ``PRNGKey(200 + b)``
and the operating-point closed loops ``PRNGKey(400 + b)``."""
LEARN_CHAIN_KEY, LEARN_CLOSED_LOOP_KEY, LEARN_KEY_OFFSET = 300, 301, 11
"""The learnt policy's chain and closed-loop walks, and the learning loop's key
``PRNGKey(seed + 11)``."""


class _Solved(NamedTuple):
    """One solved policy's arrays, as :func:`~compassgait.policy.policy_from_result` reads
    them."""

    policy: np.ndarray
    values: np.ndarray
    q: None


def nearest_policy(table: TransitionTable, acts, policy, probs, values=None) -> Policy:
    """The :class:`~compassgait.policy.Policy` of a nearest-bin ``policy`` [S] solved on
    ``table`` (action set ``acts`` [A]) for ``probs`` [K] (``values`` [S]: its V, default 0;
    no Q: a nearest-bin lookup needs none)."""
    v = np.zeros(table.n_states) if values is None else values
    return policy_from_result(_Solved(policy=policy, values=v, q=None), table, acts, probs)


def _check_start(table: TransitionTable, x0, start_index: int) -> None:
    """The walks start where x0 [4] bins: ``start_index`` must be that grid state."""
    if int(table.grid.bin(x0)) != int(start_index):
        raise ValueError(f"start_index={start_index}: x0 bins to grid state "
                         f"{int(table.grid.bin(x0))} (the walks start where x0 bins)")


class _Setting(NamedTuple):
    """Where a policy of one action set is walked: its table, the terrain probs [K], the
    model, the start state x0 [4] (SI) and the walks' length km [m]."""

    table: TransitionTable
    probs: np.ndarray
    params: ModelParams
    x0: np.ndarray
    km: float


def _evaluate(policy: Policy, ev, at: _Setting) -> EvaluationResult:
    """One evaluator's result for ``policy`` (its own ``key``)."""
    return evaluate_policy(ev.key, policy, [ev], params=at.params, x0=at.x0, table=at.table,
                           probs=at.probs, heights=at.table.heights, target_m=at.km)[ev.name]


def _closed_loop(key, policy: Policy, at: _Setting, walkers: int, max_steps: int,
                 off_grid: str, record: bool = False) -> EvaluationResult:
    """The closed loop of ``policy`` on the continuous model (:class:`ClosedLoop`)."""
    ev = ClosedLoop(n_walkers=int(walkers), max_steps=int(max_steps), off_grid=off_grid,
                    final_x=False, record=record, key=key)
    return _evaluate(policy, ev, at)


def _chain(key, policy: Policy, at: _Setting, walk: dict,
           record: bool = False) -> EvaluationResult:
    """The tensor chain of ``policy`` (its QSD MFPT and ``walk["n_walkers"]`` walks)."""
    ev = Chain(kind="tensor", n_walkers=int(walk["n_walkers"]),
               max_steps=int(walk["max_steps"]), record=record, key=key)
    return _evaluate(policy, ev, at)


def tune_at_table_6_1(params: ModelParams, max_iterations: int,
                      ch4_summary: str | None = None) -> dict:
    """The Table 6.1 descent (ramped profile; read from ch4's ``summary.json`` when it holds
    one), a flat-profile descent, and the single-step curves of the printed, tuned and flat
    bounds at Table 6.1 (speed [m/s], SCT in both normalisations, fallen, Eq. 4.4 metric)."""
    t61 = thesis.TABLE_6_1
    x61 = thesis.state_si(t61["state"])
    a61 = np.deg2rad(t61["alpha_des_deg"])
    printed = np.asarray(thesis.TABLE_6_2_BOUNDS)
    res = {}
    d61 = None
    if ch4_summary and Path(ch4_summary).exists():
        d61 = json.loads(Path(ch4_summary).read_text()).get("descent", {}).get("table_6_1")
    if d61 is not None:
        res["tuned_bounds"], res["tuned_source"] = d61["bounds"], str(ch4_summary)
    else:
        d = descend(params, x61, a61, t61["terrain_m"], max_iterations=int(max_iterations))
        res["tuned_bounds"], res["tuned_source"] = d.bounds.tolist(), "descend here"
    df = descend(params, x61, a61, t61["terrain_m"], kp_base=FLAT_KP_SI, kd_base=FLAT_KD_SI,
                 max_iterations=int(max_iterations))
    res["flat_bounds"] = df.bounds.tolist()
    for name, b, kp, kd in (("printed", printed, None, None),
                            ("tuned", res["tuned_bounds"], None, None),
                            ("flat", res["flat_bounds"], FLAT_KP_SI, FLAT_KD_SI)):
        kw = {} if kp is None else {"kp_base": kp, "kd_base": kd}
        c, m = evaluate_bounds(params, np.asarray(b)[None], x61, a61, t61["terrain_m"], **kw)
        res[f"curve_{name}"] = {"speed": np.asarray(c.speed[0]),
                                "sct_thesis_3g": np.asarray(c.sct[0]),
                                "sct_total_mass": np.asarray(c.sct_total_mass[0]),
                                "fallen": np.asarray(c.fallen[0]),
                                "metric": float(m.value[0])}
    return res


def ab_gap(a: dict, b: dict, mfpt_a: float, mode: str) -> dict:
    """Closed loop (b) minus chain (a): speed, SCT (3g) and MFPT [steps], and both sides."""
    return {"off_grid": mode, "speed_mps": b["speed_mps"] - a["speed_mps"],
            "sct_thesis_3g": b["sct_thesis_3g"] - a["sct_thesis_3g"],
            "mfpt_steps": b["mfpt_censored_mle"] - mfpt_a,
            "chain": {"speed_mps": a["speed_mps"], "sct_thesis_3g": a["sct_thesis_3g"],
                      "mfpt_steps": mfpt_a},
            "closed_loop": {"speed_mps": b["speed_mps"], "sct_thesis_3g": b["sct_thesis_3g"],
                            "mfpt_censored_mle": b["mfpt_censored_mle"]}}


def grid_decides(table: TransitionTable, acts, pols, res: dict, *, params: ModelParams, x0,
                 probs, triples, km: float, closed_loop: dict, labels, centres,
                 chain_edges, off_box, chain_mfpts=None) -> dict:
    """Where the grid decides the answer, for one action set: the grid-edge fraction of the
    chain's successors, the closed loop's off-box fraction per axis, and the
    closed-loop-minus-chain gap under both off-grid rules, for the thesis triple and one
    representative triple per operating point (``closed_loop["op_walkers"]`` walkers each).

    pols [B, S]: the triples' policies; res: :func:`sweep_action_set`'s result so far (its
    ``chain`` and thesis-triple closed loops); labels, centres: the operating points;
    chain_mfpts [B]: the triples' chain MFPTs when the caller has them (default: each
    representative's tensor chain is evaluated here)."""
    chain = res["chain"]
    sp = np.array([c["speed_mps"] for c in chain])
    sc = np.array([c["sct_thesis_3g"] for c in chain])
    nop = int(closed_loop.get("op_walkers", 0))
    at = _Setting(table, probs, params, x0, km)
    out = {"thesis_triple": {
        "chain_successor_edges": chain_edges[0], "closed_loop_off_box": off_box,
        "gap": {m: ab_gap(chain[0], res[f"closed_loop_{m}"],
                          res["chain_mfpt_thesis_triple"], m) for m in OFF_GRID_MODES}},
        "chain_edge_any_per_triple": [e["any"] for e in chain_edges],
        "chain_x3_low_per_triple": [e["x3"]["low"] for e in chain_edges],
        "operating_points": []}
    ok = np.isfinite(sp) & np.isfinite(sc) & np.array(
        [c["completed_fraction"] > 0 for c in chain])
    reps = representative(labels, np.where(ok, sp, np.nan), np.where(ok, sc, np.nan), centres)
    for c, b in enumerate(reps):
        pol_b = nearest_policy(table, acts, pols[b], probs)
        if chain_mfpts is None:
            one = {"n_walkers": 1, "max_steps": 1}  # the chain's MFPT is exact: no walks used
            m_b = _chain(jax.random.PRNGKey(0), pol_b, at, one).mfpt_steps
        else:
            m_b = float(chain_mfpts[b])
        pt = {"point": c, "triple_index": b, "weights": triples[b],
              "centre": np.asarray(centres)[c], "members": int(np.sum(labels == c)),
              "chain_successor_edges": chain_edges[b], "chain_mfpt": m_b,
              "closed_loop_off_box": {}, "gap": {}}
        for mode in OFF_GRID_MODES if nop > 0 else ():
            r = _closed_loop(jax.random.PRNGKey(POINT_KEY_BASE + b), pol_b, at, nop,
                             closed_loop["max_steps"], mode, record=True)
            rec = r.extra["records"]
            pt["closed_loop_off_box"][mode] = off_box_fractions(table.grid, rec.x, rec.active)
            pt["gap"][mode] = ab_gap(chain[b], r.summary, m_b, mode)
            del rec, r
        out["operating_points"].append(pt)
    if reps:
        f = int(np.argmax(np.asarray(centres)[:, 0]))
        p = out["operating_points"][f]
        out["fastest_point"] = {
            "point": f, "speed_mps": float(np.asarray(centres)[f, 0]),
            "x3_first_value_rad_s": float(np.asarray(table.grid.x3)[0]),
            "chain_successors_at_x3_first": p["chain_successor_edges"]["x3"]["low"],
            "closed_loop_at_x3_first": {
                m: v["x3"]["edge_low"] for m, v in p["closed_loop_off_box"].items()},
            "closed_loop_below_x3_box": {
                m: v["x3"]["low"] for m, v in p["closed_loop_off_box"].items()}}
    return out


def _chain_walks(res: dict, policies, at: _Setting, cw: dict) -> tuple:
    """Each triple's 1 km chain walks (a) into ``res`` (``chain``, the thesis triple's chain
    MFPTs, ``chain_seconds``) -> (chain summaries, successor edge fractions, chain MFPTs)."""
    t1 = time.perf_counter()
    chain, chain_edges, chain_mfpts = [], [], []
    for b, pol_b in enumerate(policies):
        r = _chain(jax.random.PRNGKey(CHAIN_KEY_BASE + b), pol_b, at, cw, record=True)
        chain.append(r.summary)
        chain_mfpts.append(r.mfpt_steps)
        chain_edges.append(edge_fractions(at.table.grid, successor_counts(
            r.extra.pop("successors"), at.table.n_states)))
        if b == 0:
            m0 = (r.mfpt_steps, r.mfpt_from_start)
        del r
    res["chain_seconds"] = time.perf_counter() - t1
    res["chain"] = chain
    res["chain_mfpt_thesis_triple"], res["chain_mfpt_from_start"] = m0
    return chain, chain_edges, chain_mfpts


def _thesis_triple_closed_loops(res: dict, policy: Policy, at: _Setting, cl: dict) -> dict:
    """The thesis triple's closed loop (b) under both off-grid rules into ``res``
    (``closed_loop_<rule>``, ``closed_loop_seconds``) -> {rule: off-box fractions}."""
    t1 = time.perf_counter()
    off_box = {}
    for mode in OFF_GRID_MODES:
        r = _closed_loop(jax.random.PRNGKey(CLOSED_LOOP_KEY), policy, at, cl["n_walkers"],
                         cl["max_steps"], mode, record=True)
        rec = r.extra["records"]
        res[f"closed_loop_{mode}"] = r.summary
        off_box[mode] = off_box_fractions(at.table.grid, rec.x, rec.active)
        del rec, r
    res["closed_loop_seconds"] = time.perf_counter() - t1
    return off_box


def sweep_action_set(table: TransitionTable, acts, triples, probs, *, params: ModelParams,
                     x0, start_index: int, km: float, chain_walk: dict, closed_loop: dict,
                     batch_size: int, closed_loop_sweep: bool, seed: int,
                     policy_path=None, info: dict | None = None) -> dict:
    """One action set of Fig. 6.1 through the thesis's pipeline (JSON-able dict).

    table: its nearest-bin table; triples [B, 3] (the thesis triple first); probs [K];
    x0 [4] (SI) and its grid state ``start_index``; km: the walks' length [m]. One batched VI
    over every triple, 1 km chain walks (a) of each triple's policy
    (``chain_walk["n_walkers"]``), the thesis triple's chain MFPT and its closed-loop walks
    (b) under both off-grid rules (``closed_loop["n_walkers"]``), with
    ``closed_loop_sweep`` every triple's closed loop too (``closed_loop["sweep_walkers"]``,
    rule 'nearest'), the operating points (and a k = 3 k-means), and
    :func:`grid_decides`. ``policy_path``: where to save the thesis triple's policy (.npy);
    ``info``: entries to record first (e.g. the set's bounds and heuristic weights).
    """
    _check_start(table, x0, start_index)
    cw, cl = chain_walk, closed_loop
    at = _Setting(table, probs, params, x0, km)
    res = {"n_actions": table.n_actions, "table_shape": list(table.next_index.shape),
           **(info or {})}
    t1 = time.perf_counter()
    # every weight triple in one batched call (one operator, batches of batch_size per jitted
    # solve); return_q=False drops each batch's [bs, S, A] Q at once, so only policies,
    # values and iterations are kept (the full [B, S, A] Q was ~0.8 GB at 99 actions)
    support = terrain.discrete(np.asarray(probs), np.asarray(table.heights)) > 0
    op = TransitionOperator.from_table(table, support=support)
    sol = solve_weights(table, probs, triples, batch_size=int(batch_size), operator=op,
                        return_q=False)
    pols, values = np.asarray(sol.policy), np.asarray(sol.values)
    res["vi_iterations"] = np.asarray(sol.iterations)
    del sol, op
    res["vi_seconds"] = time.perf_counter() - t1
    res["vi_seconds_per_triple"] = res["vi_seconds"] / triples.shape[0]
    policies = [nearest_policy(table, acts, pols[b], probs, values[b])
                for b in range(triples.shape[0])]
    chain, chain_edges, chain_mfpts = _chain_walks(res, policies, at, cw)
    off_box = _thesis_triple_closed_loops(res, policies[0], at, cl)
    res["closed_loop_walker_steps"] = sum(
        res[f"closed_loop_{m_}"]["mean_steps"] * int(cl["n_walkers"]) for m_ in OFF_GRID_MODES)
    nsw = int(cl["sweep_walkers"])
    if closed_loop_sweep and nsw > 0:
        sweep_cl = []
        for b, pol_b in enumerate(policies):
            sweep_cl.append(_closed_loop(jax.random.PRNGKey(SWEEP_KEY_BASE + b), pol_b, at,
                                         nsw, cl["max_steps"], "nearest").summary)
        res["closed_loop_sweep_nearest"] = sweep_cl
    sp = np.array([c["speed_mps"] for c in chain])
    sc = np.array([c["sct_thesis_3g"] for c in chain])
    ok = np.array([c["completed_fraction"] > 0 for c in chain])
    lab, cen = operating_points(np.where(ok, sp, np.nan), np.where(ok, sc, np.nan))
    res["operating_points"] = {"n": int(cen.shape[0]), "centres": cen, "labels": lab,
                               "normalization": "thesis_3g", "tol": POINT_TOL}
    klab, kcen = kmeans_points(np.where(ok, sp, np.nan), np.where(ok, sc, np.nan), 3,
                               int(seed))
    res["kmeans3"] = {"centres": kcen, "labels": klab}
    res["grid_decides"] = grid_decides(table, acts, pols, res, params=params, x0=x0,
                                       probs=probs, triples=triples, km=km, closed_loop=cl,
                                       labels=lab, centres=cen, chain_edges=chain_edges,
                                       off_box=off_box, chain_mfpts=chain_mfpts)
    res["policy_thesis_triple_actions_used"] = int(np.unique(pols[0][1:]).size)
    if policy_path is not None:
        np.save(policy_path, pols[0])
    return res


def learn_and_walk(table: TransitionTable, acts, probs, weights, *, params: ModelParams, x0,
                   start_index: int, km: float, seed: int, learn: dict, chain_walk: dict,
                   closed_loop: dict) -> dict:
    """The thesis's on-trajectory learning loop (``learn``: max_steps, max_km) for the
    ``weights`` triple, then its policy walked on the chain and in closed loop (rule
    'nearest'): steps, falls, per-km speed and SCT, and the two walks' summaries."""
    _check_start(table, x0, start_index)
    t1 = time.perf_counter()
    r = learn_on_trajectory(jax.random.PRNGKey(int(seed) + LEARN_KEY_OFFSET), table, probs,
                            weights, max_steps=int(learn["max_steps"]), params=params,
                            km_m=km, max_km=int(learn["max_km"]))
    n = int(r.n_km)
    res = {"steps": int(r.steps), "falls": int(r.falls), "n_km": n,
           "converged": bool(r.converged), "seconds": time.perf_counter() - t1,
           "km_speed": np.asarray(r.km_speed[:n]), "km_sct": np.asarray(r.km_sct[:n]),
           "km_fell_before": np.asarray(r.km_fell_before[:n])}
    pol = nearest_policy(table, acts, r.policy, probs)
    at = _Setting(table, probs, params, x0, km)
    res["chain"] = _chain(jax.random.PRNGKey(LEARN_CHAIN_KEY), pol, at, chain_walk).summary
    res["closed_loop_nearest"] = _closed_loop(
        jax.random.PRNGKey(LEARN_CLOSED_LOOP_KEY), pol, at, closed_loop["n_walkers"],
        closed_loop["max_steps"], "nearest").summary
    return res


__all__ = [
    "CHAIN_KEY_BASE", "CLOSED_LOOP_KEY", "LEARN_CHAIN_KEY", "LEARN_CLOSED_LOOP_KEY",
    "LEARN_KEY_OFFSET", "POINT_KEY_BASE", "SWEEP_KEY_BASE", "ab_gap", "grid_decides",
    "learn_and_walk", "nearest_policy", "sweep_action_set", "tune_at_table_6_1",
]
