"""Evaluate a policy: the closed loop on the continuous model and its chains, one result type.

:func:`evaluate_policy` runs a solved :class:`~compassgait.policy.Policy` through any set of
*evaluators* and returns a :class:`PolicyEvaluation` with one :class:`EvaluationResult` per
evaluator, all with the same fields:

- :class:`ClosedLoop`: 1 km walks of the true walker on the continuous model
  (:func:`compassgait.closed_loop.run_closed_loop`, the policy looked up at the true state
  with its own interpolation rule); its MFPT from the conditional Monte Carlo end rate
  (:func:`compassgait.analysis.end_rate.closed_loop_end_rate`, ``end_rate=True``) or from the
  counted ends (the censored MLE, with an exact Poisson interval);
- :class:`Chain` of a ``kind`` (:data:`compassgait.mdp.chain.CHAIN_KINDS`): the policy's
  Markov chain (:class:`~compassgait.mdp.chain.PolicyChain`) on the thesis's tensor grid
  with nearest binning (``tensor``), on the interpolated successors (``interpolated``), with
  the closed loop's lookup at each successor (``successor_lookup``) or on a Saglam & Byl
  mesh of the states the closed loop reaches (``mesh``); its MFPT from the quasi-stationary
  distribution (exact for the chain: the interval is the point) and its 1 km walks.

Falls and grid exits are counted apart everywhere: ``falls`` are physical falls, and
``grid_exits`` walks that ended because the state left the grid (the closed loop has no
policy there; on a chain, an end labelled by a side of the grid's box).
"""

from __future__ import annotations

import equinox as eqx
import jax
import numpy as np
import scipy.stats

from compassgait.analysis.end_rate import closed_loop_end_rate
from compassgait.analysis.walks import walk_summary
from compassgait.closed_loop import run_closed_loop
from compassgait.mdp.chain import CHAIN_KINDS, end_mass, operator_chain, tensor_chain
from compassgait.mdp.grid import box_sides
from compassgait.mdp.interpolation import fall_mass, sample_starts, state_weights
from compassgait.mdp.mesh import (
    DEFAULT_MAX_POINTS,
    MESH_BLOCK,
    mesh_summary,
    policy_mesh,
)
from compassgait.mdp.mesh import as_policy_chain as mesh_policy_chain
from compassgait.mdp.mfpt import chain_mfpt
from compassgait.mdp.successor_chain import as_policy_chain as successor_policy_chain
from compassgait.mdp.successor_chain import successor_chain
from compassgait.mdp.successors import Successors
from compassgait.mdp.table import TransitionTable
from compassgait.mdp.walk import KM_M, WalkStats, walk_chain
from compassgait.model.params import ModelParams
from compassgait.policy import Policy

MFPT_METHODS = ("qsd", "end_rate", "censored_mle", "censored_bound")
"""How an MFPT was measured: the chain's quasi-stationary distribution (exact for the chain),
the closed loop's conditional Monte Carlo end rate, the closed loop's counted ends (censored
MLE, exact Poisson interval), or no end seen (``mfpt_steps`` is the 95 % lower bound)."""
Z_95_POISSON_ZERO = float(scipy.stats.chi2.ppf(0.975, 2) / 2.0)
"""Upper 97.5 % Poisson limit on the mean for 0 counted events (3.689): with 0 ends in N
steps, MFPT >= N / 3.689 at 95 % (two-sided interval)."""


class ClosedLoop(eqx.Module):
    """The closed loop on the continuous model: ``n_walkers`` walks of ``target_m`` (default
    the evaluation's) from the evaluation's x0, at most ``max_steps`` steps each;
    ``off_grid`` ``"stop"`` (a state off the grid ends the walk, a grid exit) or ``"nearest"``
    (look the policy up at the nearest edge and walk on); ``end_rate``: measure the MFPT by
    conditional Monte Carlo (needs ``off_grid="stop"`` and >= 2 walkers); ``final_x``: keep
    each walker's last true state (``extra["final_x"]`` [W, 4], e.g. where it left the grid);
    ``continuous_sigma`` (m): draw each step's height from the untruncated N(0, sigma^2)
    instead of the evaluation's binned ``probs`` over ``heights``; ``off_box``: record the
    walks and count the walkers whose true state left the grid's box at least once
    (``extra["off_box"]``: ``walkers``, ``step_fraction`` of all steps taken off the box; with
    ``off_grid="nearest"`` those walkers walk on, so the box is no end);
    ``record``: keep the walks' records (``extra["records"]``: the
    :class:`~compassgait.closed_loop.WalkRecord` [W, T], the true state, height, action and
    ``active`` per walker and iteration; the walks are the same);
    ``key``: this evaluator's own PRNG key (default: ``fold_in(key, i)`` for the i-th
    evaluator)."""

    n_walkers: int = eqx.field(static=True, default=64)
    max_steps: int = eqx.field(static=True, default=4000)
    off_grid: str = eqx.field(static=True, default="stop")
    end_rate: bool = eqx.field(static=True, default=False)
    final_x: bool = eqx.field(static=True, default=True)
    continuous_sigma: float | None = eqx.field(static=True, default=None)
    off_box: bool = eqx.field(static=True, default=False)
    record: bool = eqx.field(static=True, default=False)
    key: jax.Array | None = None

    @property
    def name(self) -> str:
        return "closed_loop"


class Chain(eqx.Module):
    """The policy's chain of ``kind`` (:data:`compassgait.mdp.chain.CHAIN_KINDS`), walked by
    ``n_walkers`` walkers of at most ``max_steps`` steps; ``radius`` (grid cells),
    ``match_action`` and ``max_points``: the mesh's (``kind="mesh"``); ``record``: keep each
    step's successor point (``extra["successors"]`` [W, max_steps], -1 after the walk ended,
    0 for the ending step; the walks are the same); ``key`` as in :class:`ClosedLoop`."""

    kind: str = eqx.field(static=True, default="tensor")
    n_walkers: int = eqx.field(static=True, default=1000)
    max_steps: int = eqx.field(static=True, default=10_000)
    radius: float = eqx.field(static=True, default=0.25)
    match_action: bool = eqx.field(static=True, default=True)
    max_points: int = eqx.field(static=True, default=DEFAULT_MAX_POINTS)
    record: bool = eqx.field(static=True, default=False)
    key: jax.Array | None = None

    @property
    def name(self) -> str:
        return f"mesh_r{self.radius:g}" if self.kind == "mesh" else self.kind


class EvaluationResult(eqx.Module):
    """One evaluator's numbers (plain Python values).

    kind: ``"closed_loop"`` or a chain kind; walkers; completed_1km: fraction of walks that
    reached the target distance; falls, grid_exits: walks that ended by a fall / by leaving
    the grid; speed_mps (total distance / total time); sct_3g
    (E / (3 g D), the thesis's normalisation) and sct_total_mass (E / (M g D)); energy_per_step_j;
    mfpt_steps with mfpt_ci95 (lo, hi) and mfpt_method (:data:`MFPT_METHODS`);
    steps: steps walked in all, each walk's ending step included (the exposure of the
    closed loop's counted MFPT); mfpt_from_start (a chain's expected steps from its start;
    the closed loop: None);
    end_mass: per step, where the walk ends (fall and each box side; chains: under the QSD,
    closed loop with the end rate: on its steps), or None; summary: the walks'
    :func:`compassgait.analysis.walks.walk_summary` (ends counted as on the chains before:
    every end is a fall there); extra: evaluator-specific numbers (a mesh's points and snap
    ratio, the end-rate record); stats: the walks' :class:`WalkStats` [W].
    """

    kind: str
    walkers: int
    completed_1km: float
    falls: int
    grid_exits: int
    steps: int
    speed_mps: float
    sct_3g: float
    sct_total_mass: float
    energy_per_step_j: float
    mfpt_steps: float
    mfpt_ci95: tuple
    mfpt_method: str
    mfpt_from_start: float | None
    end_mass: dict | None
    summary: dict
    extra: dict
    stats: WalkStats

    def to_record(self) -> dict:
        """The JSON record of this result (no arrays; inf written as None)."""
        def num(v):
            return None if v is None or not np.isfinite(v) else float(v)

        return {"kind": self.kind, "walkers": self.walkers, "completed_1km": self.completed_1km,
                "falls": self.falls, "grid_exits": self.grid_exits, "steps": self.steps,
                "speed_mps": self.speed_mps, "sct_3g": self.sct_3g,
                "sct_total_mass": self.sct_total_mass,
                "energy_per_step_j": self.energy_per_step_j,
                "mfpt_steps": num(self.mfpt_steps),
                "mfpt_ci95": [num(self.mfpt_ci95[0]), num(self.mfpt_ci95[1])],
                "mfpt_method": self.mfpt_method, "mfpt_from_start": num(self.mfpt_from_start),
                "end_mass": self.end_mass}


class PolicyEvaluation(eqx.Module):
    """:func:`evaluate_policy`'s result: ``results`` {evaluator name: EvaluationResult} (in
    the evaluators' order; a name is ``"closed_loop"``, a chain kind, or ``"mesh_r<radius>"``),
    ``chains`` {name: the PolicyChain that was evaluated} and ``mfpt`` {name: its
    :class:`~compassgait.mdp.mfpt.MFPTResult` (per-point steps to the end, the QSD)}."""

    results: dict
    chains: dict
    mfpt: dict

    def __getitem__(self, name: str) -> EvaluationResult:
        return self.results[name]

    def to_record(self) -> dict:
        return {k: r.to_record() for k, r in self.results.items()}


def _poisson_mfpt(steps: int, ends: int) -> tuple[float, tuple, str]:
    """(MFPT, 95 % interval, method) from ``ends`` counted in ``steps`` steps (exact Poisson:
    the chi-square limits of the count, MFPT = steps / count)."""
    if ends == 0:
        lo = steps / Z_95_POISSON_ZERO if steps > 0 else 0.0
        return lo, (lo, float("inf")), "censored_bound"
    c_lo = scipy.stats.chi2.ppf(0.025, 2 * ends) / 2.0
    c_hi = scipy.stats.chi2.ppf(0.975, 2 * ends + 2) / 2.0
    return steps / ends, (steps / c_hi, steps / c_lo), "censored_mle"


def _merged(st: WalkStats) -> WalkStats:
    """Walk stats with every end counted as ``fell`` (the chains' convention for summaries)."""
    return eqx.tree_at(lambda s: (s.fell, s.left_grid), st,
                       (st.fell | st.left_grid, st.left_grid & False))


def _steps_to_end(st: WalkStats, kind: str) -> np.ndarray:
    """Steps each walker took, the one that ended its walk included [W]. On the closed loop
    a grid exit is a completed step (the walker stops before the next one), so only a fall
    adds one; on a chain the ending step is not among the successful ``steps`` either way."""
    n = np.asarray(st.steps).astype(np.int64) + np.asarray(st.fell)
    return n if kind == "closed_loop" else n + np.asarray(st.left_grid)


def _result(kind, st: WalkStats, params, target_m, mfpt, ci, method, *, from_start=None,
            ends=None, extra=None, summary_stats=None) -> EvaluationResult:
    a = walk_summary(st, params, target_m)
    summ = a if summary_stats is None else walk_summary(summary_stats, params, target_m)
    steps = int(np.sum(_steps_to_end(st, kind)))
    return EvaluationResult(
        kind=kind, walkers=a["n_walkers"], completed_1km=a["completed_fraction"],
        falls=a["falls"], grid_exits=a["left_grid"], steps=steps, speed_mps=a["speed_mps"],
        sct_3g=a["sct_thesis_3g"], sct_total_mass=a["sct_total_mass"],
        energy_per_step_j=a["energy_per_step_j"], mfpt_steps=float(mfpt),
        mfpt_ci95=(float(ci[0]), float(ci[1])), mfpt_method=method,
        mfpt_from_start=None if from_start is None else float(from_start),
        end_mass=ends, summary=summ, extra={} if extra is None else extra, stats=st)


def _check(policy, evaluators, params, x0, table, successors, target_m):
    if not isinstance(policy, Policy):
        raise ValueError("policy: expected a compassgait.policy.Policy (e.g. from "
                         "compassgait.load_policy or the solve that made it)")
    if not isinstance(params, ModelParams):
        raise ValueError("params: expected a compassgait.ModelParams")
    x = np.asarray(x0, np.float64)
    if x.shape != (4,) or not np.all(np.isfinite(x)):
        raise ValueError(f"x0: expected a finite Poincaré state [4] (SI), got {x.tolist()}")
    if not target_m > 0:  # inf: no target (walks until they end or reach max_steps)
        raise ValueError(f"target_m={target_m}: must be > 0 m (inf: no target)")
    evaluators = tuple(evaluators)
    if not evaluators:
        raise ValueError("evaluators: give at least one (ClosedLoop() or Chain(kind=...))")
    names = set()
    for i, ev in enumerate(evaluators):
        if not isinstance(ev, ClosedLoop | Chain):
            raise ValueError(f"evaluators[{i}]: expected ClosedLoop or Chain, got "
                             f"{type(ev).__name__}")
        if ev.name in names:
            raise ValueError(f"evaluators[{i}]: {ev.name!r} given twice")
        names.add(ev.name)
        if ev.n_walkers < 1 or ev.max_steps < 1:
            raise ValueError(f"evaluators[{i}] ({ev.name}): n_walkers={ev.n_walkers}, "
                             f"max_steps={ev.max_steps}: must be >= 1")
        if isinstance(ev, ClosedLoop):
            if ev.off_grid not in ("stop", "nearest"):
                raise ValueError(f"evaluators[{i}].off_grid={ev.off_grid!r}: must be 'stop' "
                                 "or 'nearest'")
            if ev.end_rate and (ev.off_grid != "stop" or ev.n_walkers < 2):
                raise ValueError(f"evaluators[{i}].end_rate: needs off_grid='stop' and "
                                 f"n_walkers >= 2, got {ev.off_grid!r}, {ev.n_walkers}")
            cs = ev.continuous_sigma
            if cs is not None and not (np.isfinite(cs) and cs > 0):
                raise ValueError(f"evaluators[{i}].continuous_sigma={cs}: must be a finite "
                                 "sigma > 0 m (None: the binned heights)")
            if cs is not None and ev.end_rate:
                raise ValueError(f"evaluators[{i}]: end_rate needs the binned heights "
                                 "(continuous_sigma=None)")
            continue
        if ev.kind not in CHAIN_KINDS:
            raise ValueError(f"evaluators[{i}].kind={ev.kind!r}: must be one of {CHAIN_KINDS}")
        if ev.kind == "tensor":
            if not isinstance(table, TransitionTable):
                raise ValueError(f"evaluators[{i}] (tensor): needs table= (the policy's "
                                 "TransitionTable)")
            policy.check_matches(table=table)
        if ev.kind in ("interpolated", "successor_lookup"):
            if not isinstance(successors, Successors):
                raise ValueError(f"evaluators[{i}] ({ev.kind}): needs successors= (the "
                                 "policy grid's Successors, e.g. successors_for_table)")
            policy.check_matches(grid=successors.grid)
        if ev.kind == "successor_lookup" and policy.q is None:
            raise ValueError(f"evaluators[{i}] (successor_lookup): the policy has no Q [S, A]")
        if ev.kind == "mesh" and not ev.radius > 0:
            raise ValueError(f"evaluators[{i}].radius={ev.radius}: must be > 0 grid cells")
    return evaluators


def _off_box(policy: Policy, rec) -> dict:
    """Walkers whose recorded true state left the policy grid's box at least once, and the
    fraction of steps taken off it (the box of the policy's lookup rule, :func:`box_sides`)."""
    below, above = box_sides(policy.grid, np.asarray(rec.x),
                             closed=policy.interpolation != "nearest")
    active = np.asarray(rec.active, bool)
    off = (below | above).any(axis=-1) & active
    n = int(active.sum())
    return {"walkers": int(off.any(axis=-1).sum()),
            "step_fraction": float(off.sum() / n) if n else 0.0}


def _policy_q(policy: Policy) -> np.ndarray:
    """Q [S, A] whose greedy action is the policy's lookup (a nearest policy without Q: cost
    0 for the policy's action, 1 otherwise)."""
    if policy.q is not None:
        return np.asarray(policy.q)
    pol = np.asarray(policy.policy)
    return (np.arange(policy.n_actions)[None, :] != pol[:, None]).astype(np.float64)


def _chain_of(ev: Chain, key, policy: Policy, params, x0, table, successors, probs, heights,
              n_walkers, weights, operator):
    """(PolicyChain, starts or None, extra) of a chain evaluator."""
    rule = policy.interpolation
    grid = policy.grid
    pol = np.asarray(policy.policy)
    if ev.kind == "tensor":
        s0 = int(grid.bin(x0))
        if s0 == 0:
            raise ValueError(f"x0={np.asarray(x0).tolist()}: bins off the policy's grid")
        succ = None
        if isinstance(successors, Successors) and successors.grid == grid:
            succ = (successors.next_state, successors.fallen)
        return tensor_chain(table, probs, pol, s0, successors=succ), None, {}
    if ev.kind == "interpolated":
        idx, w = successors.weights(rule, "stop") if weights is None else weights
        xi, xw = state_weights(grid, x0, rule)
        tab = successors.table("stop") if table is None else table
        ch = operator_chain(grid, idx, w, tab, probs, pol, rule=rule,
                            start=(np.asarray(xi), np.asarray(xw)),
                            successors=(successors.next_state, successors.fallen),
                            fall=np.asarray(fall_mass(idx, w, probs)), operator=operator)
        starts = sample_starts(jax.random.fold_in(key, 1), grid, x0, n_walkers, rule)
        return ch, starts, {}
    if ev.kind == "successor_lookup":
        idx, w = successors.weights(rule, "stop") if weights is None else weights
        tab = successors.table("stop") if table is None else table
        sc = successor_chain(grid, idx, w, tab, np.asarray(policy.q),
                             np.asarray(probs), x0, rule)
        ch = successor_policy_chain(sc, probs, grid=grid, rule=rule,
                                    successors=(successors.next_state, successors.fallen))
        return ch, None, {"pairs": sc.n_pairs}
    mesh = policy_mesh(params, grid, policy.actions, _policy_q(policy), x0, probs, heights,
                       radius=ev.radius, rule=rule, max_points=ev.max_points,
                       match_action=ev.match_action, block=MESH_BLOCK)
    return (mesh_policy_chain(mesh, probs, grid=grid, rule=rule), None,
            {"radius": ev.radius, **mesh_summary(grid, mesh, probs, rule=rule)})


def evaluate_policy(key, policy: Policy, evaluators, *, params: ModelParams, x0,
                    table: TransitionTable | None = None, successors: Successors | None = None,
                    probs=None, heights=None, target_m: float = KM_M,
                    weights=None, operator=None) -> PolicyEvaluation:
    """Evaluate ``policy`` with each of ``evaluators`` (module docstring).

    key: PRNG key (evaluator i uses ``fold_in(key, i)`` unless it carries its own ``key``);
    policy: a :class:`~compassgait.policy.Policy`; evaluators: :class:`ClosedLoop` and
    :class:`Chain` configs; params: the model; x0 [4] (SI): the start state; table: the
    policy's :class:`~compassgait.mdp.table.TransitionTable` (``tensor`` chains);
    successors: the grid's :class:`~compassgait.mdp.successors.Successors` (``interpolated``
    and ``successor_lookup`` chains; they also label a tensor chain's exits by side);
    probs [K] over heights [K] (m): the terrain (default: the policy's); target_m: the walks'
    distance (default 1 km; ``inf``: walk until the end or ``max_steps``); weights: the
    successors' (index, weight) [S, A, K, V] under the policy's rule, when the caller has them
    (default: computed from ``successors``); operator: the interpolated
    :class:`~compassgait.mdp.operator.TransitionOperator` of those weights, when the caller
    has it (the chain's Q is then the operator's, bit for bit). Every argument is checked
    before any work.
    """
    evaluators = _check(policy, evaluators, params, x0, table, successors, float(target_m))
    probs = np.asarray(policy.probs if probs is None else probs, np.float64)
    heights = np.asarray(policy.heights if heights is None else heights, np.float64)
    if probs.shape != heights.shape:
        raise ValueError(f"probs: expected [K] = [{heights.size}] like heights, got "
                         f"{probs.shape}")
    x0 = np.asarray(x0, np.float64)
    results, chains, mfpts = {}, {}, {}
    for i, ev in enumerate(evaluators):
        k = jax.random.fold_in(key, i) if ev.key is None else ev.key
        if isinstance(ev, ClosedLoop):
            recorded = ev.end_rate or ev.off_box or ev.record
            out = run_closed_loop(k, params, policy.grid, policy.actions, policy.lookup, x0,
                                  probs, ev.n_walkers, heights=heights, target_m=target_m,
                                  max_steps=ev.max_steps, off_grid=ev.off_grid,
                                  interpolation=policy.interpolation, final_x=ev.final_x,
                                  record=recorded, continuous_sigma=ev.continuous_sigma)
            st = out.stats
            n_steps = int(np.sum(_steps_to_end(st, "closed_loop")))
            n_ends = int(np.sum(np.asarray(st.fell)) + np.sum(np.asarray(st.left_grid)))
            extra = {"final_x": np.asarray(out.final_x)} if ev.final_x else {}
            if ev.off_box:
                extra["off_box"] = _off_box(policy, out.records)
            if ev.record:
                extra["records"] = out.records
            ends = None
            if ev.end_rate:
                rate = closed_loop_end_rate(params, policy.grid, policy.actions, out.records, probs,
                                            heights, rule=policy.interpolation, stats=st)
                mfpt, ci, method = rate["mfpt"], tuple(rate["mfpt_95"]), "end_rate"
                extra["end_rate"] = rate
                ends = dict(rate["per_step"])
            else:
                mfpt, ci, method = _poisson_mfpt(n_steps, n_ends)
            results[ev.name] = _result("closed_loop", st, params, target_m, mfpt, ci, method,
                                       ends=ends, extra=extra)
            continue
        chain, starts, extra = _chain_of(ev, k, policy, params, x0, table, successors, probs,
                                         heights, ev.n_walkers, weights, operator)
        m = chain_mfpt(chain)
        st = walk_chain(k, chain, ev.n_walkers, target_m=target_m, max_steps=ev.max_steps,
                        starts=starts, split_exits=True, record=ev.record)
        if ev.record:
            st, extra["successors"] = st[0], np.asarray(st[1])
        qsd = np.asarray(m.qsd)
        ends = end_mass(chain, qsd) if qsd.sum() > 0 else None
        results[ev.name] = _result(ev.kind, st, params, target_m, m.mfpt, (m.mfpt, m.mfpt),
                                   "qsd", from_start=m.mfpt_from_start, ends=ends,
                                   extra={**extra, "lambda2": float(m.lambda2)},
                                   summary_stats=_merged(st))
        chains[ev.name] = chain
        mfpts[ev.name] = m
    return PolicyEvaluation(results=results, chains=chains, mfpt=mfpts)


__all__ = [
    "Chain", "ClosedLoop", "EvaluationResult", "MFPT_METHODS", "PolicyEvaluation",
    "evaluate_policy",
]
