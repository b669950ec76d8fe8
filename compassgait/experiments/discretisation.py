"""Beyond the thesis: does the discretisation decide the answer? Nearest vs simplex transitions
on Table 5.1 at several strides and on a grid fitted to the reachable successors.

For every grid (Table 5.1 at each stride in ``strides``, and ``Grid.fit`` iterated from the
``fitted.base_stride`` grid) the 9 x 6 walking action set is simulated once with the
successors kept continuous (:func:`compassgait.mdp.grid_fit.simulate_successors`). For each rule
in ``rules`` the transition operator is built from the same simulation (``nearest``: the
thesis's binning; ``simplex``: Kuhn-simplex barycentric weights), value iteration is solved for
the thesis's Eq. 6.1 weight triple and for the robustness cost (Eq. 5.3) at ``sigma``, and:

- (a) walks on the chain (start sampled from the start state's weights), 1 km target;
- (b) closed-loop walks on the continuous model with the strict off-grid rule (a walker whose
  true state leaves the grid stops), the policy looked up with the same rule (greedy action of
  the interpolated Q for ``simplex``);
- MFPT of the chain (quasi-stationary distribution) vs the closed loop's censored MLE;
- the low-roughness MFPT of the robustness policy (is MFPT = inf an artefact of binning?).

Writes <out>/{summary.json, config.json, fig_discretisation_gap.png}; successors are cached as
<out>/successors/<spec hash>.npz (reused while their spec hash matches).

    python experiments/discretisation.py [--quick] [--set strides=[3,2]] [--out DIR]
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from compassgait import terrain, thesis
from compassgait.analysis.end_rate import closed_loop_end_rate
from compassgait.analysis.walks import exit_side_counts, walk_summary
from compassgait.closed_loop import run_closed_loop
from compassgait.control.action import Action
from compassgait.control.heuristic import heuristic_actions
from compassgait.evaluate import Chain, ClosedLoop, evaluate_policy
from compassgait.experiment import CONFIG_RULES, parse_config
from compassgait.io import write_json
from compassgait.mdp.chain import operator_chain
from compassgait.mdp.costs import (
    expected_cost,
    expected_cost_terms,
    robustness_cost,
    weighted_cost_bar,
)
from compassgait.mdp.grid import Grid, box_sides
from compassgait.mdp.grid_fit import (
    MARGIN_SPACINGS,
    fit_axes,
    fit_walk_axes,
)
from compassgait.mdp.interpolation import (
    check_rule,
    fall_mass,
    interpolate,
    state_weights,
)
from compassgait.mdp.mesh import MESH_BLOCK, mesh_summary, mesh_walks, policy_mesh
from compassgait.mdp.mfpt import chain_mfpt
from compassgait.mdp.successor_chain import (
    exit_mass,
    successor_chain,
    successor_chain_mfpt,
    successor_chain_walks,
    vertex_disagreement,
)
from compassgait.mdp.successors import Successors, cached_successors
from compassgait.mdp.table import TransitionTable
from compassgait.mdp.value_iteration import operator_value_iteration
from compassgait.model.params import ModelParams
from compassgait.policy import Policy

CONFIG = {
    "seed": 0,
    "max_step_time_s": 5.0,
    "chunk_size": 65536,
    "sigma": 0.01,
    "weights": [1.0, 1.25, 0.0325],  # (W_R, W_E, W_S): the thesis's walking triple
    "step_sizes_deg": None,  # None = the 9 of Table 5.1
    "heuristic_weights": [0.0, 0.2, 0.4, 0.6, 0.8, 1.0],
    "strides": [3, 2, 1],  # Table 5.1 strides (an int, or 4 ints per entry)
    "rules": ["nearest", "simplex"],
    "fitted": {"enabled": True, "base_stride": 2, "coverage": 0.999, "iterations": 1,
               "max_gap_mass": 0.15, "max_added": 4},
    "low_sigmas": [0.004, 0.006, 0.008],  # robustness MFPT: finite or inf?
    "gamma": 0.9,
    "tol": 1e-10,
    "km_m": 1000.0,
    "chain_walk": {"n_walkers": 500, "max_steps": 6000},
    "closed_loop": {"n_walkers": 32, "max_steps": 4000},
    # where the 1 km closed-loop walks end without one fall or grid exit, their censored MLE
    # is infinite: then walk without a distance target, to measure the MFPT instead of
    # bounding it (n_walkers x max_steps steps; 0 walkers: off)
    # (grids: the grid labels to run them on; None = every grid; exit_sides: also return
    # each walker's last true state and count the grid exits per axis side; end_rate: also
    # record the walks and estimate their end rate from each step's end probability, the
    # conditional Monte Carlo of compassgait.analysis.end_rate)
    "long_walk": {"n_walkers": 128, "max_steps": 20000, "grids": None, "exit_sides": False,
                  "end_rate": False},
    # also evaluate the interpolated chains with the closed loop's policy lookup (the greedy
    # action of interpolated Q at each continuous successor; compassgait.mdp.successor_chain)
    "successor_chain": True,
    # also evaluate each row's closed-loop policy on Saglam & Byl meshes of the states it
    # reaches (compassgait.mdp.mesh; radii in grid cells, finest last; [] = off; grids: the
    # grid labels to run it on, None = every grid; max_points: a larger mesh is recorded as
    # refused; match_action: snap each successor only to points taking its own action)
    "mesh_chain": {"radii": [], "grids": ["walkfit"], "max_points": 200_000,
                   "match_action": True},
    # a grid meshed where the closed-loop walker goes (Grid.fit's Saglam & Byl anchor, on
    # walked states): walk the simplex `cost` policy of the `base_stride` grid, record its
    # states, and fit_walk_axes to them (refine: Table 5.1 spacing divisors on X2..X4)
    "walk_fit": {"enabled": True, "base_stride": 1, "cost": "tradeoff", "n_walkers": 32,
                 "max_steps": 2000, "refine": [4, 2, 2], "coverage": 0.999, "iterations": 1,
                 # the last iteration's divisors (None: refine); the earlier grids, their
                 # walks and cached successors stay those of `refine`
                 "final_refine": None,
                 # values added below/above X2, X3, X4 of the last grid ([3, 2] integers;
                 # None: none), spaced by Table 5.1's spacing ("base") or the fine one
                 "final_margin": None, "final_margin_spacing": "base"},
}
QUICK = {
    "strides": [3, 2],
    "max_step_time_s": 2.0,
    "chain_walk": {"n_walkers": 300, "max_steps": 4000},
    "closed_loop": {"n_walkers": 16, "max_steps": 3000},
    "long_walk": {"n_walkers": 32, "max_steps": 10000},
    # refine [2, 1, 1], not the full study's [4, 2, 2]: that grid has 84,150 states, and its
    # simplex operator (weights [S, A, K, 5] plus the operator's per-contribution arrays)
    # outgrows a 23.5 GiB machine (measured: killed at 23.9 GiB RSS at that stage)
    "walk_fit": {"base_stride": 2, "n_walkers": 16, "max_steps": 1000, "refine": [2, 1, 1]},
}
TINY = {  # seconds, not minutes (tests of the orchestration; numbers meaningless)
    "strides": [[6, 3, 4, 4]], "max_step_time_s": 1.5, "chunk_size": 512,
    "step_sizes_deg": [25.0, 30.0], "heuristic_weights": [0.0, 1.0],
    "fitted": {"base_stride": [6, 3, 4, 4], "iterations": 1, "max_added": 1},
    "low_sigmas": [0.005], "km_m": 5.0,
    "chain_walk": {"n_walkers": 8, "max_steps": 30},
    "closed_loop": {"n_walkers": 2, "max_steps": 20},
    "long_walk": {"n_walkers": 2, "max_steps": 40, "exit_sides": True, "end_rate": True},
    "mesh_chain": {"radii": [2.0], "grids": ["walkfit"]},
    "walk_fit": {"base_stride": [6, 3, 4, 4], "n_walkers": 2, "max_steps": 20,
                 "refine": [1, 1, 1], "iterations": 2, "final_refine": [1, 1, 2],
                 "final_margin": [[0, 0], [0, 0], [0, 1]], "final_margin_spacing": "fine"},
}

_STRIDE = {"lo": 1, "integer": True}
RULES = {
    "seed": {"lo": 0, "integer": True}, "max_step_time_s": {"lo": 0.0, "lo_open": True},
    "chunk_size": {"lo": 1, "integer": True}, "sigma": {"lo": 0.0, "lo_open": True},
    "weights": {"lo": 0.0}, "heuristic_weights": {"lo": 0.0, "hi": 1.0},
    "step_sizes_deg": {"lo": 0.0, "lo_open": True, "hi": 180.0, "hi_open": True},
    "fitted.coverage": {"lo": 0.5, "hi": 1.0, "lo_open": True, "hi_open": True},
    "fitted.iterations": {"lo": 1, "integer": True},
    "fitted.max_gap_mass": {"lo": 0.0, "hi": 1.0, "lo_open": True},
    "fitted.max_added": {"lo": 0, "integer": True},
    "low_sigmas": {"lo": 0.0, "lo_open": True}, "gamma": {"lo": 0.0, "hi": 1.0,
                                                         "hi_open": True},
    "tol": {"lo": 0.0, "lo_open": True}, "km_m": {"lo": 0.0, "lo_open": True},
    "chain_walk.n_walkers": {"lo": 1, "integer": True},
    "chain_walk.max_steps": {"lo": 1, "integer": True},
    "closed_loop.n_walkers": {"lo": 1, "integer": True},
    "closed_loop.max_steps": {"lo": 1, "integer": True},
    "long_walk.n_walkers": {"lo": 0, "integer": True},
    "long_walk.max_steps": {"lo": 1, "integer": True},
    "walk_fit.n_walkers": {"lo": 1, "integer": True},
    "walk_fit.iterations": {"lo": 1, "integer": True},
    "walk_fit.max_steps": {"lo": 1, "integer": True},
    "walk_fit.refine": {"lo": 1.0}, "walk_fit.final_refine": {"lo": 1.0},
    "walk_fit.coverage": {"lo": 0.5, "hi": 1.0, "lo_open": True, "hi_open": True},
    "mesh_chain.radii": {"lo": 0.0, "lo_open": True},
    "mesh_chain.max_points": {"lo": 1, "integer": True},
}
"""Allowed ranges of the config entries (checked before any work)."""

COSTS = ("tradeoff", "robustness")


def _check(cfg):

    for r in cfg["rules"]:
        if check_rule(r) == "multilinear":
            raise ValueError("--set rules: 'multilinear' is not part of this study "
                             "(nearest, simplex, simplex_x1_nearest)")
    for s in list(cfg["strides"]) + [cfg["fitted"]["base_stride"],
                                     cfg["walk_fit"]["base_stride"]]:
        a = np.asarray(s)
        if a.shape not in ((), (4,)) or np.any(a < 1):
            raise ValueError(f"--set strides: each stride must be an int >= 1 or 4 of them, "
                             f"got {s!r}")
    for sec, name in (("long_walk", "exit_sides"), ("long_walk", "end_rate"),
                      ("mesh_chain", "match_action")):
        if not isinstance(cfg[sec][name], bool):
            raise ValueError(f"--set {sec}.{name}={cfg[sec][name]!r}: expected true or false")
    for name in ("long_walk", "mesh_chain"):
        lg = cfg[name]["grids"]
        if lg is not None and (not isinstance(lg, list)
                               or not all(isinstance(g, str) for g in lg)):
            raise ValueError(f"--set {name}.grids={lg!r}: expected a list of grid labels "
                             f"(e.g. [\"walkfit\"]) or None")
    if not isinstance(cfg["mesh_chain"]["radii"], list):
        raise ValueError(f"--set mesh_chain.radii={cfg['mesh_chain']['radii']!r}: expected a "
                         f"list of radii > 0 (grid cells), e.g. [0.5, 0.25]")
    wf = cfg["walk_fit"]
    if wf["enabled"]:
        if "simplex" not in cfg["rules"]:
            raise ValueError("--set walk_fit.enabled: needs 'simplex' in rules (it walks the "
                             "simplex policy)")
        if wf["cost"] not in COSTS:
            raise ValueError(f"--set walk_fit.cost={wf['cost']!r}: must be one of {COSTS}")
        m = wf["final_margin"]
        if m is not None and (np.shape(m) != (3, 2) or not all(
                isinstance(v, int) and not isinstance(v, bool) and v >= 0
                for row in m for v in row)):
            raise ValueError(f"--set walk_fit.final_margin={m!r}: expected [3, 2] integers "
                             f">= 0 (cells below, above X2, X3, X4)")
        if wf["final_margin_spacing"] not in MARGIN_SPACINGS:
            raise ValueError(f"--set walk_fit.final_margin_spacing="
                             f"{wf['final_margin_spacing']!r}: must be one of {MARGIN_SPACINGS}")
        for name in ("refine", "final_refine"):
            if (wf[name] is not None or name == "refine") and np.shape(wf[name]) != (3,):
                raise ValueError(f"--set walk_fit.{name}={wf[name]!r}: expected 3 spacing "
                                 f"divisors (X2, X3, X4), each >= 1")


def _label(stride) -> str:
    a = np.atleast_1d(np.asarray(stride, int))
    return "stride" + "x".join(str(int(v)) for v in a)


def _inside(grid, xs, ws) -> float:
    """Weighted fraction of states xs [M, 4] inside the grid's closed box."""
    return float(np.sum(ws * _box(grid, xs)) / np.sum(ws))


def _box(grid, xs):
    """States xs [M, 4] inside the grid's closed box (:func:`box_sides`; NaN is outside)."""
    below, above = box_sides(grid, xs)
    return ~(below | above).any(-1) & np.isfinite(xs).all(-1)


def _rel(a, b):
    return float(abs(b - a) / abs(a)) if a not in (0.0,) and np.isfinite(a) and \
        np.isfinite(b) else float("inf")


ZERO_EVENT_95 = 3.0
"""-ln(0.05) = 2.996, rounded (the rule of three): with no fall in T geometric trials, the MFPT is
at least T / 3.0 at 95 % (one-sided)."""


def long_walk(cfg, key, params, grid, actions, policy_arg, x0, probs, heights, rule):
    """Closed-loop walks with no distance target (see CONFIG["long_walk"]) -> summary dict
    with the censored MLE of the MFPT, or its 95 % lower bound where nothing ended."""

    lw = cfg["long_walk"]
    sides = bool(lw["exit_sides"])
    rate = bool(lw["end_rate"])
    t0 = time.perf_counter()
    out = run_closed_loop(key, params, grid, actions, policy_arg, x0, probs,
                          lw["n_walkers"], heights=heights, target_m=float("inf"),
                          max_steps=lw["max_steps"], off_grid="stop", interpolation=rule,
                          final_x=sides, record=rate)
    st = out.stats
    s = walk_summary(st, params, float("inf"))
    steps = int(np.sum(np.asarray(st.steps)))
    ended = s["falls"] + s["left_grid"]
    res = {"n_walkers": int(lw["n_walkers"]), "max_steps": int(lw["max_steps"]),
           "steps": steps, "falls": s["falls"], "left_grid": s["left_grid"],
           "mfpt_censored_mle": s["mfpt_censored_mle"],
           "mfpt_lower_95": steps / ZERO_EVENT_95 if ended == 0 else None,
           "speed_mps": s["speed_mps"], "sct_total_mass": s["sct_total_mass"]}
    if sides:
        res["exits_per_step"] = exit_sides_per_step(grid, out.final_x, st.left_grid, steps)
    if rate:

        t1 = time.perf_counter()
        res["end_rate"] = closed_loop_end_rate(params, grid, actions, out.records, probs, heights,
                                               rule=rule, stats=st)
        res["end_rate"]["s"] = time.perf_counter() - t1
    res["wall_s"] = time.perf_counter() - t0
    return res


def end_rate_ratio(mfpt_chain: float, long: dict | None) -> dict | None:
    """Chain MFPT / the long walks' conditional Monte Carlo MFPT (``long["end_rate"]``), with
    the 95 % interval of the walks' estimate carried over (None where it did not run)."""
    if long is None or long.get("end_rate") is None:
        return None
    e = long["end_rate"]
    lo, hi = e["mfpt_95"]

    def div(b):
        return float(mfpt_chain) / b if b > 0 and np.isfinite(b) else float("nan")

    return {"ratio": div(e["mfpt"]), "ratio_95": [div(hi), div(lo)]}


def exit_sides_per_step(grid, final_x, left_grid, steps: int) -> dict:
    """Grid exits of closed-loop walks per step and axis side (final_x [W, 4]: each walker's
    last true state; left_grid [W]): :func:`analysis.walks.exit_side_counts` / steps."""

    c = exit_side_counts(grid, final_x, left_grid)
    return {k: (v / steps if steps > 0 else float("nan")) for k, v in c.items()}


def long_ratio_bound(mfpt_chain: float, long: dict | None) -> float:
    """Chain MFPT / the long walks' 95 % lower bound, where they ended no walk: the largest
    chain / closed-loop ratio consistent with them at 95 % (nan where they measured an MLE,
    or did not run)."""
    if long is None or long.get("mfpt_lower_95") is None:
        return float("nan")
    return float(mfpt_chain) / float(long["mfpt_lower_95"])


class _Study(NamedTuple):
    """The model, action set, terrain and start state of one run."""

    cfg: dict
    out: Path
    params: ModelParams
    actions: Action
    heights: np.ndarray
    probs: jax.Array
    x0: jax.Array

    def successors(self, grid: Grid, label: str) -> Successors:
        """The grid's successors, cached under ``<out>/successors`` by content."""
        return cached_successors(self.out / "successors", self.params, grid, self.actions,
                                 self.heights, chunk_size=self.cfg["chunk_size"], label=label)

    def evaluate(self, label: str, succ: Successors, key):
        """:func:`evaluate_grid` on this run's settings."""
        return evaluate_grid(self.cfg, label, succ, self.params, self.actions, self.x0,
                             self.probs, key)


def _setup(cfg: dict, out: Path) -> _Study:
    sizes = (None if cfg["step_sizes_deg"] is None
             else np.deg2rad(np.asarray(cfg["step_sizes_deg"], float)))
    heights = np.asarray(thesis.TERRAIN_HEIGHTS_M)
    return _Study(cfg, out, ModelParams(max_step_time=cfg["max_step_time_s"]),
                  heuristic_actions(thesis.TABLE_6_2_BOUNDS, cfg["heuristic_weights"], sizes),
                  heights, terrain.gaussian(cfg["sigma"], heights),
                  thesis.state_si(thesis.WALK_START_STATE))


class _GridRun(NamedTuple):
    """What every row of one simulated grid shares."""

    cfg: dict
    label: str
    succ: Successors
    table: TransitionTable
    heights: np.ndarray
    probs: jax.Array
    params: ModelParams
    actions: Action
    x0: jax.Array

    @property
    def grid(self) -> Grid:
        return self.table.grid


def _low_sigma_mfpts(g: _GridRun, rule: str, idx, w, op) -> dict:
    """The robustness policy's chain MFPT at each of ``low_sigmas`` (is MFPT = inf an artefact
    of the binning?)."""
    cfg, table = g.cfg, g.table
    low = {}
    for s_low in cfg["low_sigmas"]:
        p_low = jnp.asarray(terrain.gaussian(s_low, g.heights))
        r_low = operator_value_iteration(op, p_low, expected_cost(robustness_cost(table), p_low),
                                         gamma=cfg["gamma"], tol=cfg["tol"])
        m_low = chain_mfpt(operator_chain(
            g.grid, idx, w, table, np.asarray(p_low), np.asarray(r_low.policy[0]), rule=rule,
            fall=np.asarray(fall_mass(idx, w, p_low)), operator=op))
        low[f"{s_low:g}"] = float(m_low.mfpt)
    return low


def _extra_walks(g: _GridRun, keys, *, rule: str, q, pol, closed: dict, vertex_qsd, weights,
                 policy_arg):
    """The row's optional stages: long closed-loop walks (where the 1 km walks ended none),
    the successor-lookup chain and the mesh chains -> (long, successor row, mesh rows)."""
    cfg, (k_a, k_b) = g.cfg, keys
    long = None
    lw_grids = cfg["long_walk"]["grids"]
    if (cfg["long_walk"]["n_walkers"] > 0 and closed["falls"] + closed["left_grid"] == 0
            and (lw_grids is None or g.label in lw_grids)):
        # a key of its own (not from the split chain), so every other number of the study is
        # unchanged by this stage
        long = long_walk(cfg, jax.random.fold_in(k_b, 1), g.params, g.grid, g.actions,
                         policy_arg, g.x0, g.probs, g.heights, rule)
    succ_row = None
    if rule != "nearest" and cfg["successor_chain"]:
        succ_row = successor_lookup(g, jax.random.fold_in(k_a, SUCCESSOR_WALK_KEY), rule=rule,
                                    q=q, policy=pol, weights=weights, closed=closed, long=long,
                                    vertex_qsd=vertex_qsd)
    mesh_rows = None
    mg = cfg["mesh_chain"]["grids"]
    if cfg["mesh_chain"]["radii"] and (mg is None or g.label in mg):
        mesh_rows = mesh_lookup(g, jax.random.fold_in(k_a, MESH_WALK_KEY), rule=rule, q=q,
                                closed=closed, long=long)
    return long, succ_row, mesh_rows


def _print_row(label, rule, cost, a, bb, mfpt, long, succ_row) -> None:
    print(f"[discretisation] {label:>14} {rule:>8} {cost:>10}: chain v="
          f"{a['speed_mps']:.3f} done={a['completed_fraction']:.2f} | closed v="
          f"{bb['speed_mps']:.3f} done={bb['completed_fraction']:.2f} left="
          f"{bb['left_grid']} | MFPT chain {mfpt:.4g} closed {bb['mfpt_censored_mle']:.4g}"
          + ("" if long is None else
             f" long {long['mfpt_censored_mle']:.4g} ({long['falls']} falls, "
             f"{long['left_grid']} exits in {long['steps']} steps)")
          + ("" if succ_row is None else
             f" | successor lookup v={succ_row['walks']['speed_mps']:.3f} MFPT "
             f"{succ_row['mfpt_qsd']:.4g} ({succ_row['pairs']} pairs)"))


def _evaluate_row(g: _GridRun, keys, *, rule: str, cost: str, vi, b: int, idx, w, op,
                  low: dict, times: dict):
    """One (rule, cost) row: the operator's chain (every vertex takes its own action), the
    1 km closed loop and the optional stages -> (row, (policy, chain QSD, Q)) of
    ``vi``'s ``b``-th cost."""
    cfg, grid = g.cfg, g.grid
    k_a, k_b = keys
    pol = np.asarray(vi.policy[b])
    policy = Policy(policy=jnp.asarray(pol, jnp.int32), values=vi.values[b], q=vi.q[b],
                    grid=grid, actions=g.actions, heights=jnp.asarray(g.heights),
                    probs=g.probs, interpolation=rule, table_spec_hash=g.table.spec_hash)
    common = {"params": g.params, "x0": g.x0, "table": g.table, "successors": g.succ,
              "target_m": float(cfg["km_m"]), "weights": (idx, w), "operator": op}
    t0 = time.perf_counter()
    ev_a = evaluate_policy(k_a, policy, [Chain(
        kind="interpolated", n_walkers=cfg["chain_walk"]["n_walkers"],
        max_steps=cfg["chain_walk"]["max_steps"], key=k_a)], **common)
    t_a = time.perf_counter() - t0
    m = ev_a.mfpt["interpolated"]
    a = ev_a["interpolated"].summary
    xi, xw = state_weights(grid, jnp.asarray(g.x0), rule)
    m_start = float(interpolate(jnp.asarray(m.per_state), xi, xw))
    t0 = time.perf_counter()
    ev_b = evaluate_policy(k_b, policy, [ClosedLoop(
        n_walkers=cfg["closed_loop"]["n_walkers"], max_steps=cfg["closed_loop"]["max_steps"],
        off_grid="stop", final_x=False, key=k_b)], **common)
    bb = ev_b["closed_loop"].summary
    t_b = time.perf_counter() - t0
    long, succ_row, mesh_rows = _extra_walks(g, keys, rule=rule, q=vi.q[b], pol=pol, closed=bb,
                                             vertex_qsd=m.qsd, weights=(idx, w),
                                             policy_arg=policy.lookup)
    mfpt = float(m.mfpt)
    row = {
        "grid": g.label, "n_grid": grid.n_grid, "shape": list(grid.shape), "rule": rule,
        "cost": cost, "vi_iterations": int(np.max(np.asarray(vi.iterations))),
        "operator_entries": int(np.sum(np.asarray(op.entry_row) >= 0)), **times,
        "chain_s": t_a, "closed_loop_s": t_b,
        "mfpt_chain_qsd": mfpt, "mfpt_chain_from_start": m_start,
        "mfpt_closed_loop_mle": bb["mfpt_censored_mle"],
        "mfpt_ratio_chain_over_closed": _mfpt_ratio(m.mfpt, bb),
        "closed_loop_long": long,
        "mfpt_ratio_chain_over_long": _mfpt_ratio(m.mfpt, long),
        # no fall in the long walks either: the closed loop's MFPT is at least its 95 % bound,
        # so the ratio is at most this (95 %)
        "mfpt_ratio_chain_over_long_max_95": long_ratio_bound(mfpt, long),
        "mfpt_ratio_chain_over_long_end_rate": end_rate_ratio(mfpt, long),
        "low_sigma_mfpt_robustness": low if cost == "robustness" else None,
        "chain": a, "closed_loop": bb, "successor_chain": succ_row, "mesh_chain": mesh_rows,
        "speed_gap_rel": _rel(a["speed_mps"], bb["speed_mps"]),
        "sct_gap_rel": _rel(a["sct_total_mass"], bb["sct_total_mass"]),
        "completed_gap": float(bb["completed_fraction"] - a["completed_fraction"]),
    }
    _print_row(g.label, rule, cost, a, bb, mfpt, long, succ_row)
    return row, (pol, np.asarray(m.qsd), np.asarray(vi.q[b]))


def evaluate_grid(cfg, label, succ, params, actions, x0, probs, key):
    """Every rule x cost on one simulated grid -> (list of result dicts, {(rule, cost):
    (policy [S], chain QSD [S], Q [S, A])})."""
    table = succ.table("stop")
    g = _GridRun(cfg, label, succ, table, np.asarray(table.heights), jnp.asarray(probs), params,
                 actions, x0)
    cost_t = weighted_cost_bar(expected_cost_terms(table, g.probs), jnp.asarray(cfg["weights"]))
    cost_r = expected_cost(robustness_cost(table), g.probs)
    rows, walked = [], {}
    for rule in cfg["rules"]:
        t0 = time.perf_counter()
        idx, w = succ.weights(rule, "stop")
        op = succ.operator(rule, "stop")
        t_op = time.perf_counter() - t0
        t0 = time.perf_counter()
        vi = operator_value_iteration(op, g.probs, jnp.stack([cost_t, cost_r]),
                                      gamma=cfg["gamma"], tol=cfg["tol"])
        t_vi = time.perf_counter() - t0
        low = _low_sigma_mfpts(g, rule, idx, w, op)
        for b, cost in enumerate(COSTS):
            k_a, k_b, key = jax.random.split(key, 3)
            row, walked[(rule, cost)] = _evaluate_row(
                g, (k_a, k_b), rule=rule, cost=cost, vi=vi, b=b, idx=idx, w=w, op=op, low=low,
                times={"operator_build_s": t_op, "vi_s": t_vi})
            rows.append(row)
        # this rule's weights and operator go before the next rule's are built (two
        # interpolated operators of a 46,240-state grid do not fit beside each other in 23 GB)
        del idx, w, op, vi
    return rows, walked


SUCCESSOR_WALK_KEY = 7
"""``fold_in`` of a row's chain-walk key for the successor-lookup chain's walks (so every
other number of the row is unchanged by them)."""


def _mfpt_ratio(mfpt_chain: float, closed: dict | None) -> float:
    m = None if closed is None else closed.get("mfpt_censored_mle")
    return (float(mfpt_chain) / m if m is not None and np.isfinite(m) and m > 0
            else float("nan"))


def successor_lookup(g: _GridRun, key, *, rule: str, q, policy, weights, closed: dict,
                     long: dict | None, vertex_qsd) -> dict:
    """The successor-lookup chain of the greedy policy of ``q`` [S, A]
    (:mod:`compassgait.mdp.successor_chain`: the closed loop's lookup inside the chain):
    its MFPT, its 1 km walks and their gaps to the closed loop ``closed`` (and ``long``)."""

    cfg, params, succ, table, probs, x0 = g.cfg, g.params, g.succ, g.table, g.probs, g.x0
    idx, w = weights
    t0 = time.perf_counter()
    grid = succ.grid
    ch = successor_chain(grid, idx, w, table, np.asarray(q), np.asarray(probs), x0, rule)
    m = successor_chain_mfpt(ch, np.asarray(probs))
    target = float(cfg["km_m"])
    st = successor_chain_walks(key, ch, probs, cfg["chain_walk"]["n_walkers"],
                               target_m=target, max_steps=cfg["chain_walk"]["max_steps"])
    a = walk_summary(st, params, target)
    qsd = np.asarray(m["qsd"])
    vq = np.asarray(vertex_qsd)
    n = np.arange(1, grid.n_states)
    exits = {  # where each chain ends its walks, per step under its QSD (sum = 1 / MFPT)
        "successor_chain": exit_mass(grid, succ.next_state, succ.fallen, probs,
                                     np.asarray(ch.state)[1:], np.asarray(ch.action)[1:],
                                     qsd[1:]) if qsd.sum() > 0 else None,
        "vertex_chain": exit_mass(grid, succ.next_state, succ.fallen, probs, n,
                                  np.asarray(policy)[1:], vq[1:]) if vq.sum() > 0 else None}
    return {
        "pairs": ch.n_pairs, "mfpt_qsd": float(m["mfpt"]),
        "mfpt_from_start": float(m["mfpt_from_start"]),
        # QSD mass on pairs whose action is not the vertex's own greedy action: how often the
        # vertex chain walks with another action than the closed loop's lookup
        "vertex_disagreement_qsd": (vertex_disagreement(ch, policy, qsd)
                                    if qsd.sum() > 0 else float("nan")),
        "walks": a, "end_mass_per_step_qsd": exits,
        **_walk_gaps(a, float(m["mfpt"]), closed, long), "s": time.perf_counter() - t0}


def _walk_gaps(walks: dict, mfpt: float, closed: dict, long: dict | None) -> dict:
    """A chain's gaps to the closed loop: its walks' speed, SCT and completion against
    ``closed`` (the 1 km walks), and its MFPT against those and the long walks ``long``."""
    return {
        "speed_gap_rel": _rel(walks["speed_mps"], closed["speed_mps"]),
        "sct_gap_rel": _rel(walks["sct_total_mass"], closed["sct_total_mass"]),
        "completed_gap": float(closed["completed_fraction"] - walks["completed_fraction"]),
        "mfpt_ratio_chain_over_closed": _mfpt_ratio(mfpt, closed),
        "mfpt_ratio_chain_over_long": _mfpt_ratio(mfpt, long),
        "mfpt_ratio_chain_over_long_max_95": long_ratio_bound(mfpt, long),
        "mfpt_ratio_chain_over_long_end_rate": end_rate_ratio(mfpt, long)}


MESH_WALK_KEY = 11
"""``fold_in`` of a row's chain-walk key for the mesh chains' walks."""


def mesh_lookup(g: _GridRun, key, *, rule: str, q, closed: dict, long: dict | None) -> list:
    """The row's closed-loop policy (greedy on ``q`` [S, A] under ``rule``) on a Saglam & Byl
    mesh of the states it reaches, for each of ``mesh_chain.radii``
    (:mod:`compassgait.mdp.mesh`): its MFPT, its 1 km walks and their gaps to the closed
    loop ``closed`` (and ``long``). A mesh over ``max_points`` is recorded as refused."""

    cfg, params, grid, actions, heights, probs, x0 = (g.cfg, g.params, g.grid, g.actions,
                                                      g.heights, g.probs, g.x0)
    mc = cfg["mesh_chain"]
    target = float(cfg["km_m"])
    out = []
    for r in mc["radii"]:
        t0 = time.perf_counter()
        try:
            mesh = policy_mesh(params, grid, actions, np.asarray(q), x0, probs, heights,
                               radius=float(r), rule=rule, max_points=int(mc["max_points"]),
                               match_action=bool(mc["match_action"]),
                               block=min(MESH_BLOCK, int(cfg["chunk_size"])), progress=True)
        except RuntimeError as e:
            out.append({"radius": float(r), "refused": str(e)})
            continue
        t_b = time.perf_counter() - t0
        summ = mesh_summary(grid, mesh, probs)
        st = mesh_walks(key, mesh, probs, cfg["chain_walk"]["n_walkers"], target_m=target,
                        max_steps=cfg["chain_walk"]["max_steps"])
        a = walk_summary(st, params, target)
        out.append({
            "radius": float(r), "match_action": bool(mc["match_action"]), "build_s": t_b,
            # snap_over_move_qsd: E[snap] / E[step's move]; near 1, drifts are erased
            **summ,
            "walks": a, **_walk_gaps(a, summ["mfpt_qsd"], closed, long),
            "s": time.perf_counter() - t0})
        e = out[-1]
        print(f"[discretisation] mesh r={r:g}: {e['points']} points, MFPT {e['mfpt_qsd']:.4g}"
              f", v={a['speed_mps']:.3f} ({e['s']:.0f} s)")
        del mesh
    return out


def _policy_cloud(succ, probs, walked):
    """Equal-weight mixture of the QSD-weighted successor clouds of every (rule, cost) policy
    (where the walker goes on that grid)."""
    xs, ws = [], []
    for pol, qsd, _ in walked.values():
        if qsd.sum() <= 0:  # a class that never falls: no QSD; use its start-free uniform
            qsd = np.ones_like(qsd)
            qsd[0] = 0.0
        x, w = succ.policy_cloud(probs, pol, qsd / qsd.sum())
        xs.append(x)
        ws.append(w / len(walked))
    return np.concatenate(xs), np.concatenate(ws)


WALK_FIT_KEY = 11
"""``fold_in`` of the seed's key for the walk-fitted grid's stage, so that every other number
of the study is unchanged by it."""


def _walk_fit(study: _Study, base_succ: Successors, base_walked: dict):
    """The walk-fitted grid (CONFIG["walk_fit"]): record closed-loop walks of the base grid's
    simplex policy, fit_walk_axes to their states, evaluate that grid; then (``iterations``
    > 1) walk that grid's own policy, fit again, ... -> (info, rows). Intermediate grids are
    labelled walkfit1, walkfit2, ..., the last one walkfit."""
    cfg, params, actions, heights, x0, probs = (study.cfg, study.params, study.actions,
                                                study.heights, study.x0, study.probs)
    wf = cfg["walk_fit"]
    n_it = int(wf["iterations"])
    key0 = jax.random.fold_in(jax.random.PRNGKey(cfg["seed"]), WALK_FIT_KEY)
    succ, walked, src = base_succ, base_walked, _label(wf["base_stride"])
    rows, history = [], []
    for it in range(n_it):
        # iteration 0 keeps the key of a one-iteration run (its numbers do not depend on
        # how many iterations follow)
        k_rec, k_eval = jax.random.split(key0 if it == 0 else jax.random.fold_in(key0, it))
        _, _, q = walked[("simplex", wf["cost"])]
        res_cl = run_closed_loop(k_rec, params, succ.grid, actions, q, x0, probs,
                                 wf["n_walkers"], heights=heights, target_m=float("inf"),
                                 max_steps=wf["max_steps"], off_grid="stop",
                                 interpolation="simplex", record=True)
        st, rec = res_cl.stats, res_cl.records
        visited = np.asarray(rec.x)[np.asarray(rec.active)]
        last = it == n_it - 1
        refine = wf["final_refine"] if last and wf["final_refine"] is not None \
            else wf["refine"]
        margin = wf["final_margin"] if last else None
        g = fit_walk_axes(visited, x0, heights, refine=refine, coverage=wf["coverage"],
                          margin=margin, margin_spacing=wf["final_margin_spacing"])
        label = "walkfit" if last else f"walkfit{it + 1}"
        print(f"[discretisation] {label}: grid {g.shape} = {g.n_grid} states from "
              f"{visited.shape[0]} visited states of {src}'s simplex {wf['cost']} policy")
        history.append({"grid": label, "walked_grid": src, "refine": list(map(float, refine)),
                        "margin": None if margin is None else np.asarray(margin).tolist(),
                        "margin_spacing": None if margin is None
                        else wf["final_margin_spacing"],
                        "shape": list(g.shape),
                        "n_grid": g.n_grid, "visited_states": int(visited.shape[0]),
                        "recording_falls": int(np.sum(np.asarray(st.fell))),
                        "recording_left_grid": int(np.sum(np.asarray(st.left_grid)))})
        succ = study.successors(g, label)
        r, walked = study.evaluate(label, succ, k_eval)
        rows += r
        src = label
    info = {
        "rule": "fit_walk_axes to the states visited by closed-loop walks of the base grid's "
                "simplex policy (then of each fitted grid's own policy)",
        "base_grid": _label(wf["base_stride"]), "cost": wf["cost"], "iterations": n_it,
        "history": history,
        "visited_states": history[-1]["visited_states"],
        "recording_falls": history[-1]["recording_falls"],
        "recording_left_grid": history[-1]["recording_left_grid"],
        "shape": list(g.shape), "n_grid": g.n_grid, "axes_si": g.to_dict(),
        "axes_thesis_units": _thesis_units(g),
        "coverage_of_successors": succ.inside_fraction(probs)}
    return info, rows


LOOKUPS = ("vertex", "successor", "mesh")
"""The chains a row's targets are read from: the operator's own (vertex) chain, the
successor-lookup chain, and the finest mesh chain that was not refused."""


def _finest_mesh(row):
    ms = [m for m in (row.get("mesh_chain") or []) if "refused" not in m]
    return min(ms, key=lambda m: m["radius"]) if ms else None


def _chain_gaps(row, lookup: str) -> dict:
    """The row's chain-vs-closed-loop gaps of the vertex chain, of the successor-lookup
    chain (``row["successor_chain"]``) or of its finest mesh chain."""
    if lookup == "vertex":
        return row
    return row["successor_chain"] if lookup == "successor" else _finest_mesh(row)


def _targets(row, gaps) -> dict:
    """The issue's targets on one row, with the gaps of one chain (:func:`_chain_gaps`)."""
    ratio = _mfpt_ratio_row(gaps, row)
    ratio_max = (gaps["mfpt_ratio_chain_over_long_max_95"]  # bounded from longer walks
                 if row.get("closed_loop_long") is not None else float("nan"))
    done = row["closed_loop"]["completed_fraction"]
    er = gaps.get("mfpt_ratio_chain_over_long_end_rate")
    return {
        "grid": row["grid"], "closed_loop_completed": done,
        "completed_ge_95pct": done >= 0.95,
        "speed_gap_rel": gaps["speed_gap_rel"], "sct_gap_rel": gaps["sct_gap_rel"],
        "speed_sct_within_2pct": gaps["speed_gap_rel"] <= 0.02 and gaps["sct_gap_rel"] <= 0.02,
        "mfpt_ratio": ratio,
        "mfpt_within_factor_2": bool(np.isfinite(ratio) and 0.5 <= ratio <= 2.0),
        # < 0.5: the chain's MFPT is below half the closed loop's at 95 % (missed, measured)
        "mfpt_ratio_max_95": ratio_max,
        # against the long walks' conditional Monte Carlo MFPT (long_walk.end_rate), with its
        # 95 % interval: within a factor of 2 at 95 % when the whole interval is
        "mfpt_ratio_end_rate": None if er is None else er["ratio"],
        "mfpt_ratio_end_rate_95": None if er is None else er["ratio_95"],
        "mfpt_within_factor_2_at_95": None if er is None else bool(
            0.5 <= er["ratio_95"][0] and er["ratio_95"][1] <= 2.0),
    }


def _mfpt_ratio_row(gaps, row) -> float:
    """The chain / closed-loop MFPT ratio of ``gaps`` (a row or its successor_chain entry):
    against the long walks where they ran, else against the 1 km walks."""
    if row.get("closed_loop_long") is not None:
        return gaps["mfpt_ratio_chain_over_long"]
    return gaps["mfpt_ratio_chain_over_closed"]


def _figure(path: Path, rows):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 3, figsize=(14, 6.5))
    unbounded = set()  # axes that got an edge arrow (one legend entry each)

    def pts(ax, xs, ys, mk, **kw):
        """Plot (xs, ys); a value that is None, nan or inf (e.g. the closed loop never ended,
        so its MFPT and the ratio have no finite value) is not dropped: it is drawn as an
        arrow at the bottom (None/nan: the ratio has no finite value, it is below any bound
        the walks give) or at the top (inf) of the axes, in the series' colour."""
        ys = [np.nan if y is None else float(y) for y in ys]
        fin = [np.isfinite(y) for y in ys]
        line, = ax.plot([x for x, f in zip(xs, fin) if f], [y for y, f in zip(ys, fin) if f],
                        mk, **kw)
        for x, y, f in zip(xs, ys, fin):
            if f:
                continue
            top = y == np.inf
            ax.annotate("", xy=(x, 1.0 if top else 0.0), xycoords=("data", "axes fraction"),
                        xytext=(x, 0.88 if top else 0.12), textcoords=("data", "axes fraction"),
                        arrowprops={"arrowstyle": "-|>", "color": line.get_color(), "lw": 1.2})
            unbounded.add(ax)
        return line
    for rule, mk in (("nearest", "o-"), ("simplex", "s-"), ("simplex_x1_nearest", "^-")):
        sel = sorted((r for r in rows if r["rule"] == rule and r["cost"] == "tradeoff"
                      and r["grid"].startswith("stride")), key=lambda r: r["n_grid"])
        walk = [r for r in rows if r["rule"] == rule and r["cost"] == "tradeoff"
                and r["grid"].startswith("walkfit")]
        fit = [r for r in rows if r["rule"] == rule and r["cost"] == "tradeoff"
               and r["grid"].startswith("fitted")]
        for ax, _key, fn in ((axs[0], "speed_gap_rel", lambda r: 100 * r["speed_gap_rel"]),
                            (axs[1], "completed", lambda r: r["closed_loop"][
                                "completed_fraction"] * 100),
                            (axs[2], "mfpt", lambda r: _mfpt_ratio_row(r, r))):
            if sel:
                line = pts(ax, [r["n_grid"] for r in sel], [fn(r) for r in sel], mk,
                           label=f"{rule} (Table 5.1 strides)")
                if fit:
                    pts(ax, [r["n_grid"] for r in fit], [fn(r) for r in fit], "*",
                        ms=12, color=line.get_color(), label=f"{rule} (fitted grid)")
                if walk:
                    pts(ax, [r["n_grid"] for r in walk], [fn(r) for r in walk], "D",
                        ms=8, color=line.get_color(),
                        label=f"{rule} (grid fitted to closed-loop walks)")
    # the simplex chains with the closed loop's policy lookup (successor_chain rows)
    succ = sorted((r for r in rows if r["cost"] == "tradeoff"
                   and r.get("successor_chain") is not None), key=lambda r: r["n_grid"])
    for rule, mk in (("simplex", "v"), ("simplex_x1_nearest", "^")):
        sr = [r for r in succ if r["rule"] == rule]
        if not sr:
            continue
        pts(axs[0], [r["n_grid"] for r in sr],
            [100 * r["successor_chain"]["speed_gap_rel"] for r in sr], mk,
            ms=9, mfc="none", color="k", label=f"{rule}, successor lookup chain")
        pts(axs[2], [r["n_grid"] for r in sr], [_mfpt_ratio_row(r["successor_chain"], r)
                                                for r in sr], mk, ms=9, mfc="none", color="k")
    # the mesh chains of the same policies, at their own number of states (mesh points)
    for rule, mk in (("nearest", "P"), ("simplex", "X"), ("simplex_x1_nearest", "h")):
        ms = [(m, r) for r in rows if r["rule"] == rule and r["cost"] == "tradeoff"
              for m in (r.get("mesh_chain") or []) if "refused" not in m]
        if ms:
            pts(axs[2], [m["points"] for m, _ in ms], [_mfpt_ratio_row(m, r) for m, r in ms],
                mk, ms=9, color="C3", label=f"{rule} policy, mesh chain")
    axs[0].set_ylabel("|speed (b) - (a)| / (a)  [%]")
    axs[1].set_ylabel("closed loop (b): 1 km walks completed [%]")
    axs[2].set_ylabel("MFPT chain (QSD) / closed loop (MLE)")
    # the study's targets, labelled: speed within 2 %, >= 95 % completed, MFPT within 2x
    axs[0].axhline(2.0, color="0.5", lw=0.8, ls="--", label="target: gap <= 2 %")
    axs[1].axhline(95.0, color="0.5", lw=0.8, ls="--", label="target: >= 95 %")
    axs[2].axhspan(0.5, 2.0, color="0.85", zorder=0, label="target: ratio within 0.5-2")
    axs[2].set_yscale("log")
    for ax in axs:
        ax.set_xscale("log")
        ax.set_xlabel("grid states N")
        ax.grid(alpha=0.3)
    from matplotlib.lines import Line2D

    for ax in axs:
        handles, _ = ax.get_legend_handles_labels()
        if ax in unbounded:
            handles.append(Line2D([], [], color="0.3", marker=r"$\downarrow$", ls="",
                                  markersize=9, label="no finite value (closed loop never "
                                                      "ended, or not measured): arrow at the edge"))
        if handles:  # below the panel, so that no legend covers the data
            ax.legend(handles=handles, fontsize=7, loc="upper center",
                      bbox_to_anchor=(0.5, -0.16))
    grids = sorted({(int(r["n_grid"]), r["grid"]) for r in rows})
    fig.suptitle("Chain (a) vs closed loop (b), thesis weights, sigma = 0.01 m; grids: "
                 + ", ".join(f"{g} ({n:,} states)" for n, g in grids), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _strided_grids(cfg) -> list:
    """(label, grid) of every stride, then the fitted and walk-fitted grids' base strides
    where they are not among them."""
    grids = [(_label(s), Grid.strided(np.asarray(s, int))) for s in cfg["strides"]]
    for part in ("fitted", "walk_fit"):
        c = cfg[part]
        lab = _label(c["base_stride"])
        if c["enabled"] and lab not in [g for g, _ in grids]:
            grids.append((lab, Grid.strided(np.asarray(c["base_stride"], int))))
    return grids


def _thesis_units(g: Grid) -> dict:
    return {"x1_m": list(map(float, g.x1)), "x2_m": list(map(float, g.x2)),
            "x3_degps": list(map(float, np.rad2deg(g.x3))),
            "x4_degps": list(map(float, np.rad2deg(g.x4)))}


def _qsd_fit(st: _Study, base_succ: Successors, walked: dict, coverage: dict, key):
    """The QSD-fitted grid (CONFIG["fitted"]): fit to where the walker goes, the successors of
    the base grid's policies weighted by their quasi-stationary distributions (both rules, both
    costs), iterated on the fitted grid's own policies -> (info, rows, key)."""
    probs, fc = st.probs, st.cfg["fitted"]
    base_label = _label(fc["base_stride"])
    base_g = base_succ.grid
    x_all, w_all = base_succ.cloud(probs)
    g_all = fit_axes(x_all, w_all, base=Grid.thesis(), coverage=fc["coverage"],
                     max_gap_mass=fc["max_gap_mass"], max_added=fc["max_added"])
    succ, lab_prev, history, rows = base_succ, base_label, [], []
    for it in range(int(fc["iterations"])):
        xs, ws = _policy_cloud(succ, probs, walked[lab_prev])
        history.append({"grid": lab_prev, "n_grid": succ.grid.n_grid,
                        "shape": list(succ.grid.shape),
                        "policy_cloud_inside": _inside(succ.grid, xs, ws)})
        g = fit_axes(xs, ws, base=base_g, coverage=fc["coverage"],
                     max_gap_mass=fc["max_gap_mass"], max_added=fc["max_added"])
        lab_prev = "fitted" if it == int(fc["iterations"]) - 1 else f"fitted{it + 1}"
        succ = st.successors(g, lab_prev)
        coverage[lab_prev] = succ.inside_fraction(probs)
        key, k = jax.random.split(key)
        r, walked[lab_prev] = st.evaluate(lab_prev, succ, k)
        rows += r
    xs, ws = _policy_cloud(succ, probs, walked[lab_prev])
    history.append({"grid": lab_prev, "n_grid": g.n_grid, "shape": list(g.shape),
                    "policy_cloud_inside": _inside(g, xs, ws)})
    info = {
        "rule": "fit_axes to the QSD-weighted successors of the base grid's policies",
        "history": history, "axes_si": g.to_dict(), "n_grid": g.n_grid,
        "table_5_1_n_grid": Grid.thesis().n_grid, "axes_thesis_units": _thesis_units(g),
        "all_actions_cloud": {
            "note": "every non-fallen successor of every base-grid state x action "
                    "(not simulated): the grid covering 99.9 % of it at Table 5.1 spacing",
            "inside_base_grid": coverage[base_label], "shape": list(g_all.shape),
            "n_grid": g_all.n_grid,
            "x4_max_degps": float(np.rad2deg(np.max(g_all.x4)))}}
    print(f"[discretisation] fitted grid {g.shape} = {g.n_grid} states "
          f"(Table 5.1: 25,650); history {history}")
    return info, rows, key


def _best_targets(cfg, rows) -> dict:
    """The targets on the best grid of each rule and lookup: most closed-loop 1 km walks
    completed, then the smallest speed gap (tradeoff cost)."""

    def best(rule, lookup):
        sel = [r for r in rows if r["rule"] == rule and r["cost"] == "tradeoff"
               and (lookup == "vertex" or _chain_gaps(r, lookup) is not None)]
        return min(sel, key=lambda r: (-r["closed_loop"]["completed_fraction"],
                                       _chain_gaps(r, lookup)["speed_gap_rel"])) if sel else None

    targets = {}
    for rule in cfg["rules"]:
        for lookup in LOOKUPS:
            r = best(rule, lookup)
            if r is not None:
                name = {"vertex": rule, "successor": f"{rule}_successor_lookup",
                        "mesh": f"{rule}_mesh_chain"}[lookup]
                targets[name] = {**_targets(r, _chain_gaps(r, lookup)),
                                 **({"mesh_radius": _finest_mesh(r)["radius"]}
                                    if lookup == "mesh" else {})}
    return targets


def main(argv=None) -> dict:
    """Run the study (``--tiny``: the TINY settings, for tests)."""
    CONFIG_RULES.setdefault("discretisation", {**RULES, "__check__": _check})
    cfg, out = parse_config("discretisation", __doc__.splitlines()[0], CONFIG, QUICK, argv,
                            tiny=TINY)
    t_start = time.perf_counter()
    st = _setup(cfg, out)
    key = jax.random.PRNGKey(cfg["seed"])
    base_label, walk_label = (_label(cfg[p]["base_stride"]) for p in ("fitted", "walk_fit"))
    rows, coverage, walked, succs = [], {}, {}, {}
    for lab, g in _strided_grids(cfg):
        succ = st.successors(g, lab)
        coverage[lab] = succ.inside_fraction(st.probs)
        key, k = jax.random.split(key)
        r, walked[lab] = st.evaluate(lab, succ, k)
        rows += r
        if lab in (base_label, walk_label):
            succs[lab] = succ

    fit_info = None
    if cfg["fitted"]["enabled"]:
        fit_info, r, key = _qsd_fit(st, succs[base_label], walked, coverage, key)
        rows += r
    walk_info = None
    if cfg["walk_fit"]["enabled"]:
        walk_info, r = _walk_fit(st, succs[walk_label], walked[walk_label])
        rows += r

    fig = out / "fig_discretisation_gap.png"
    _figure(fig, rows)
    summary = {
        "experiment": "discretisation", "quick": cfg["quick"], "sigma": cfg["sigma"],
        "weights": cfg["weights"], "off_grid_rule": "fall (chain) / stop (closed loop)",
        "coverage_of_successors": coverage, "fitted_grid": fit_info,
        "walk_fitted_grid": walk_info, "cases": rows,
        "targets_best_grid": _best_targets(cfg, rows), "figure": fig.name,
        "wall_s": time.perf_counter() - t_start,
    }
    write_json(out / "summary.json", summary)
    print(f"[discretisation] wrote {out / 'summary.json'} ({summary['wall_s']:.0f} s)")
    return json.loads((out / "summary.json").read_text())


__all__ = ["CONFIG", "QUICK", "RULES", "TINY", "evaluate_grid", "main"]
