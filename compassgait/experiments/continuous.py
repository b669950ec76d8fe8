"""The hierarchical controller on the continuous model: chapter 6's weight sweep, walked by the
true walker (the headline of ``compassgait reproduce``).

The thesis's pipeline (nearest-bin table on Table 5.1, its chain) is kept as its own column,
read from ch6_walking's summary. This experiment runs the continuous-model pipeline
(:mod:`compassgait.pipeline`) on the same action set, terrain and weight triples:

1. grid: simplex policies on a base grid (Table 5.1 at ``grid.base_stride``) for every triple
   and the robustness cost, walked closed loop; a grid fitted to the visited states
   (``fit_walk_axes``);
2. policies: simplex value iteration on the fitted grid for every triple and for the
   robustness cost (Eq. 5.3, the same 54 actions);
3. per triple: 1 km closed-loop walks on the continuous model (the policy's domain extended by
   the nearest-edge lookup, so that the MFPT counts falls; walkers that leave the grid's box
   are counted apart as grid exits) and the successor-lookup chain;
4. controllers on the same terrain draws: the hierarchical policy (thesis triple), the
   robustness policy, and the best single fixed action of a flat-gain library;
5. Fig. 5.6 on the continuous model: the robustness policy's MFPT at 12 roughness values
   from the nearest chain, the simplex chain, the successor-lookup chain and the closed loop
   (binned heights and the untruncated Gaussian);
6. spread: the thesis triple's and the robustness policy's closed-loop numbers, and every
   triple's Fig. 6.1 point, over ``spread.n_seeds`` terrain seeds.

Writes <out>/{summary.json, config.json, fig6_1_continuous.png, fig5_6_continuous.png};
successors are cached under <out>/successors/ by content, the fitted grid as a phase.

    python experiments/continuous.py [--quick] [--set closed_loop.n_walkers=32] [--out DIR]
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from compassgait import terrain, thesis
from compassgait.analysis.walks import operating_points
from compassgait.cache import cached_phase
from compassgait.control.action import Action
from compassgait.control.heuristic import FLAT_KD_SI, FLAT_KP_SI, heuristic_actions
from compassgait.evaluate import Chain, ClosedLoop, evaluate_policy
from compassgait.experiment import COUNT, NONNEG, POSITIVE, SEED, UNIT, parse_config
from compassgait.io import from_jsonable, write_json
from compassgait.mdp.grid import Grid
from compassgait.mdp.operator import TransitionOperator
from compassgait.mdp.successors import Successors, cached_successors
from compassgait.model.params import ModelParams
from compassgait.pipeline import (
    chain_entry,
    closed_loop_entry,
    fit_to_walks,
    fixed_action_policy,
    solve_policies,
    solve_robustness_sweep,
)
from compassgait.rows import Rows, get_path

CONFIG = {
    "seed": 0,
    "max_step_time_s": 5.0,
    "chunk_size": 65536,
    "sigma": 0.01,
    "weights": list(thesis.TRADEOFF_WEIGHTS),
    # the weight triples: ch6_walking's (so the thesis pipeline's column is the same
    # triples); without that summary, the thesis triple + n_random uniform ones of `seed`
    "ch6_summary": "results/ch6_walking/summary.json",
    "n_random": 40,
    "step_sizes_deg": None,  # None = the 9 of Table 5.1
    "heuristic_weights": list(thesis.HEURISTIC_WEIGHTS),
    # the fitted grid: walks of base-grid policies, fitted with refine = divisors of the base
    # grid's spacing per axis (X2, X3, X4)
    # (stride 2 with refine (4, 2, 2): Table 5.1's spacing / (2, 1, 1) over the visited
    # range, 47,312 states, the size of the discretisation study's walk-fitted grid (41,616),
    # from base policies that are 16x cheaper to solve; refine (8, 4, 4) gives 162,130)
    "grid": {"base_stride": [2, 2, 2, 2], "n_walkers": 8, "max_steps": 2000,
             "refine": [4, 2, 2], "coverage": 0.999},
    "gamma": 0.9,
    "tol": 1e-10,
    "km_m": 1000.0,
    # 20 walkers: ">= 95 % completed" is at most one fall in 20
    "closed_loop": {"n_walkers": 20, "max_steps": 6000},
    "chain": {"n_walkers": 500, "max_steps": 6000},
    "fixed_action": {"screen_walkers": 4},
    "fig5_6": {"start": thesis.ROUGHNESS_SWEEP_M[0], "stop": thesis.ROUGHNESS_SWEEP_M[1],
               "num": 12, "n_walkers": 8, "max_steps": 3000},
    # fig6_1_walkers: walkers per triple and seed for the Fig. 6.1 points' spread (0: only
    # the thesis triple and the robustness policy, with n_walkers)
    "spread": {"n_seeds": 5, "n_walkers": 20, "fig6_1_walkers": 4},
}
QUICK = {
    "max_step_time_s": 2.0,
    "n_random": 16,  # as ch6_walking's quick sweep: the same 17 triples alone and in reproduce
    "grid": {"base_stride": [2, 2, 2, 2], "n_walkers": 4, "max_steps": 1000,
             "refine": [2, 1, 1]},
    "closed_loop": {"n_walkers": 8, "max_steps": 4000},
    "chain": {"n_walkers": 100, "max_steps": 4000},
    "fixed_action": {"screen_walkers": 2},
    "fig5_6": {"n_walkers": 4, "max_steps": 1500},
    "spread": {"n_walkers": 8, "fig6_1_walkers": 0},
}
TINY = {  # seconds, not minutes (tests of the orchestration; numbers meaningless)
    "max_step_time_s": 1.5, "chunk_size": 512, "n_random": 2,
    "step_sizes_deg": [25.0, 30.0], "heuristic_weights": [0.0, 1.0], "km_m": 20.0,
    "grid": {"base_stride": [6, 3, 4, 4], "n_walkers": 2, "max_steps": 20, "refine": [1, 1, 1]},
    "closed_loop": {"n_walkers": 2, "max_steps": 60},
    "chain": {"n_walkers": 8, "max_steps": 100},
    # one walker count and step cap everywhere: one compiled closed loop for the whole run
    "fixed_action": {"screen_walkers": 2},
    "fig5_6": {"num": 2, "n_walkers": 2, "max_steps": 60},
    "spread": {"n_seeds": 2, "n_walkers": 2, "fig6_1_walkers": 2},
}
RULES = {
    "seed": SEED, "max_step_time_s": POSITIVE, "chunk_size": COUNT, "sigma": POSITIVE,
    "weights": NONNEG, "n_random": SEED, "heuristic_weights": UNIT,
    "step_sizes_deg": {**POSITIVE, "hi": 180.0, "hi_open": True},
    "grid.base_stride": COUNT, "grid.n_walkers": COUNT, "grid.max_steps": COUNT,
    "grid.refine": {"lo": 1.0}, "grid.coverage": {"lo": 0.5, "hi": 1.0, "lo_open": True,
                                                  "hi_open": True},
    "gamma": {"lo": 0.0, "hi": 1.0, "lo_open": True, "hi_open": True}, "tol": POSITIVE,
    "km_m": POSITIVE, "closed_loop.n_walkers": COUNT, "closed_loop.max_steps": COUNT,
    "chain.n_walkers": COUNT, "chain.max_steps": COUNT, "fixed_action.screen_walkers": COUNT,
    "fig5_6.start": POSITIVE, "fig5_6.stop": POSITIVE, "fig5_6.num": COUNT,
    "fig5_6.n_walkers": {"lo": 2, "integer": True}, "fig5_6.max_steps": COUNT,
    "spread.n_seeds": COUNT, "spread.n_walkers": COUNT, "spread.fig6_1_walkers": SEED,
}
"""Allowed ranges of the config entries (checked before any work)."""

COMPLETE = 0.95
"""A triple *walks* when at least this fraction of its closed-loop 1 km walks completes."""
CHAIN_REL_TOL = 0.02
"""The chain must give the closed loop's speed and SCT within 2 % ..."""
MFPT_FACTOR = 2.0
"""... and its MFPT within a factor 2, where the closed loop saw at least MIN_ENDS ends."""
MIN_ENDS = 10
KEY_GRID, KEY_WALK, KEY_CHAIN, KEY_FIXED, KEY_FIG56, KEY_SPREAD = range(6)
"""``fold_in`` tags of the seed's key per stage (each stage's numbers independent of the
others)."""


class _Run(NamedTuple):
    """What every stage of one run shares: its config, output folder and model setup."""

    cfg: dict
    out: Path
    params: ModelParams
    actions: Action
    steps_rad: np.ndarray | None
    heights: np.ndarray
    probs: jax.Array
    x0: jax.Array
    km: float
    key: jax.Array


def _setup(cfg: dict, out: Path) -> _Run:
    """The model, action set, terrain, start state and seed key of a run."""
    steps_rad = (None if cfg["step_sizes_deg"] is None
                 else np.deg2rad(np.asarray(cfg["step_sizes_deg"], float)))
    heights = np.asarray(thesis.TERRAIN_HEIGHTS_M)
    return _Run(cfg=cfg, out=out, params=ModelParams(max_step_time=float(cfg["max_step_time_s"])),
                actions=heuristic_actions(thesis.TABLE_6_2_BOUNDS, cfg["heuristic_weights"],
                                          steps_rad),
                steps_rad=steps_rad, heights=heights,
                probs=terrain.gaussian(float(cfg["sigma"]), heights),
                x0=thesis.state_si(thesis.WALK_START_STATE), km=float(cfg["km_m"]),
                key=jax.random.PRNGKey(int(cfg["seed"])))


def _triples(cfg) -> tuple[np.ndarray, list | None, dict | None]:
    """(triples [B, 3], the thesis pipeline's per-triple columns or None, ch6's single-step
    curves or None) from ch6's summary (same triples), else the thesis triple + ``n_random``
    uniform ones of ``seed``."""
    p = Path(str(cfg["ch6_summary"] or ""))
    if p.is_file():
        s = json.loads(p.read_text())
        tr = np.asarray(s["triples"], np.float64)
        pr = s["variants"]["printed"]
        sweep = pr.get("closed_loop_sweep_nearest") or [None] * len(tr)
        cols = [{"chain_completed_1km": c["completed_fraction"],
                 "closed_loop_completed_1km": None if b is None else b["completed_fraction"],
                 "chain_speed_mps": c["speed_mps"], "chain_sct_3g": c["sct_thesis_3g"]}
                for c, b in zip(pr["chain"], sweep, strict=True)]
        curves = {k: s["tune"][f"curve_{k}"] for k in ("printed", "tuned", "flat")
                  if f"curve_{k}" in s.get("tune", {})}
        return tr, cols, curves
    rng = np.random.default_rng(int(cfg["seed"]))
    return np.concatenate([np.asarray(cfg["weights"], float)[None],
                           rng.uniform(0, 1, (int(cfg["n_random"]), 3))]), None, None


def _fit_grid(run: _Run, triples) -> tuple[Grid, dict]:
    """The grid fitted to the closed-loop walks of the base grid's simplex policies (a cached
    phase) and its fitting info."""
    cfg, gc = run.cfg, run.cfg["grid"]
    base = Grid.strided(np.asarray(gc["base_stride"], int))

    def fit():
        succ = cached_successors(run.out / "successors", run.params, base, run.actions,
                                 run.heights, chunk_size=int(cfg["chunk_size"]),
                                 label="base grid")
        pols = solve_policies(succ, run.actions, run.probs, weights=triples, robustness=True,
                              gamma=cfg["gamma"], tol=cfg["tol"])
        # refine divides the base grid's own spacing (Table 5.1's at stride 1)
        g, info = fit_to_walks(jax.random.fold_in(run.key, KEY_GRID), pols, run.params, run.x0,
                               run.heights, n_walkers=int(gc["n_walkers"]),
                               max_steps=int(gc["max_steps"]), base=base, refine=gc["refine"],
                               coverage=float(gc["coverage"]))
        return {"axes": g.to_dict(), "info": {**info, "base_shape": list(base.shape)}}

    key_d = {"gc": gc, "triples": triples, "p": float(cfg["max_step_time_s"]),
             "sigma": cfg["sigma"], "actions": [cfg["step_sizes_deg"],
                                                cfg["heuristic_weights"]],
             "vi": [cfg["gamma"], cfg["tol"]], "seed": cfg["seed"]}
    r = cached_phase(run.out / "phases", "grid", key_d, fit, label="continuous grid")
    return Grid.from_dict(r["axes"]), r["info"]


class _Solved(NamedTuple):
    """The fitted grid, its successors, the simplex operator and the policies (one per
    triple, then the robustness policy)."""

    grid: Grid
    grid_info: dict
    succ: Successors
    weights: tuple  # the simplex (indices, weights) of every successor
    op: TransitionOperator
    pols: list


def _grid_and_policies(run: _Run, triples) -> _Solved:
    """Stages 1-2: the fitted grid, its successors and the simplex policies."""
    cfg = run.cfg
    grid, grid_info = _fit_grid(run, triples)
    succ = cached_successors(run.out / "successors", run.params, grid, run.actions, run.heights,
                             chunk_size=int(cfg["chunk_size"]), label="fitted grid")
    idx, w = succ.weights("simplex", "stop")
    op = TransitionOperator.from_successors(idx, w)
    pols = solve_policies(succ, run.actions, run.probs, weights=triples, robustness=True,
                          gamma=cfg["gamma"], tol=cfg["tol"], operator=op)
    print(f"[continuous] fitted grid {grid.shape} = {grid.n_states} states; successors "
          f"inside its box {succ.inside_fraction(run.probs):.4f}")
    return _Solved(grid, grid_info, succ, (idx, w), op, pols)


def _recipe(cfg) -> str:
    """The record's one-line account of how the grid and the policies were made."""
    return (f"fit_walk_axes (refine {list(cfg['grid']['refine'])}, coverage "
            f"{cfg['grid']['coverage']}) to closed-loop walks of the simplex policies of "
            f"Table 5.1 at stride {list(cfg['grid']['base_stride'])} (every triple and the "
            "robustness cost); simplex VI on the fitted grid (off-grid successors = falls)")


def _base_key(run: _Run, grid: Grid) -> dict:
    """What every cached piece after the grid depends on besides its own settings (and the
    code version)."""
    cfg = run.cfg
    return {"grid": grid.to_dict(), "seed": cfg["seed"], "sigma": cfg["sigma"],
            "p": float(cfg["max_step_time_s"]),
            "actions": [cfg["step_sizes_deg"], cfg["heuristic_weights"]],
            "vi": [cfg["gamma"], cfg["tol"]], "km": run.km}


def _evaluators(cfg, k_cl, k_ch, *, chain: bool = True, walkers=None):
    cl = cfg["closed_loop"]
    evs = [ClosedLoop(n_walkers=int(walkers or cl["n_walkers"]), max_steps=int(cl["max_steps"]),
                      off_grid="nearest", final_x=False, off_box=True, key=k_cl)]
    if chain:
        evs.append(Chain(kind="successor_lookup", n_walkers=int(cfg["chain"]["n_walkers"]),
                         max_steps=int(cfg["chain"]["max_steps"]), key=k_ch))
    return evs


def _walks(pev) -> dict:
    """Per-walker (distance, done, speed, SCT) of an evaluation's closed loop (for Fig. 6.1)."""
    r = pev["closed_loop"]
    st = r.stats
    d, t = np.asarray(st.distance), np.asarray(st.duration)
    return {"distance_m": d, "done": np.asarray(st.done),
            "fell": np.asarray(st.fell), "speed_mps": np.where(t > 0, d / np.where(t > 0, t, 1),
                                                               0.0)}


def _walk_keys(run: _Run) -> tuple[jax.Array, jax.Array]:
    """(closed-loop key, chain key): one closed-loop key, so that every controller walks the
    same terrain draws."""
    return jax.random.fold_in(run.key, KEY_WALK), jax.random.fold_in(run.key, KEY_CHAIN)


def _common(run: _Run, s: _Solved) -> dict:
    """``evaluate_policy``'s keyword arguments shared by the triples and the spread."""
    return {"params": run.params, "x0": run.x0, "successors": s.succ, "target_m": run.km,
            "weights": s.weights, "operator": s.op}


def _evaluate_triples(run: _Run, s: _Solved, triples, thesis_cols, base_key: dict):
    """Stage 3: every triple's closed loop and successor-lookup chain (one cached piece per
    triple, content-keyed, so a stopped run resumes) -> (record entries, per-walker walks)."""
    cfg = run.cfg
    k_cl, k_ch = _walk_keys(run)
    common = _common(run, s)
    entries, walks = [], []
    for b, pol in enumerate(s.pols[:-1]):
        def evaluate(pol=pol):
            pev = evaluate_policy(k_cl, pol, _evaluators(cfg, k_cl, k_ch), **common)
            return {"closed_loop": closed_loop_entry(pev["closed_loop"]),
                    "chain": chain_entry(pev["successor_lookup"]), "walks": _walks(pev)}

        r = cached_phase(run.out / "phases", f"triple_{b:03d}", {
            **base_key, "weights": triples[b], "closed_loop": cfg["closed_loop"],
            "chain": cfg["chain"]}, evaluate, label=f"continuous triple {b}")
        c, m = r["closed_loop"], r["chain"]
        entries.append({"weights": [float(v) for v in triples[b]], "closed_loop": c,
                        "chain": m, "thesis_pipeline": None if thesis_cols is None
                        else thesis_cols[b]})
        walks.append({k: np.asarray(v) for k, v in r["walks"].items()})
        print(f"[continuous] triple {b}: closed loop done {c['completed_1km']:.2f} falls "
              f"{c['falls']} exits {c['grid_exits']} v {c['speed_mps'] or 0:.3f} SCT "
              f"{c['sct_3g'] or 0:.3f} | chain v {m['speed_mps'] or 0:.3f} SCT "
              f"{m['sct_3g'] or 0:.3f} MFPT {m['mfpt_steps']}")
    return entries, walks


def _fixed_action(run: _Run, key, grid: Grid):
    """The best single fixed action of the flat-gain library (screened with few walkers:
    most completed walks, then fewest falls, then lowest SCT), evaluated like the others."""
    cfg = run.cfg
    lib = heuristic_actions(thesis.TABLE_6_2_BOUNDS, cfg["heuristic_weights"], run.steps_rad,
                            kp_base=FLAT_KP_SI, kd_base=FLAT_KD_SI)
    common = {"params": run.params, "x0": run.x0, "target_m": run.km}
    n_act = int(np.shape(lib.alpha_des)[0])
    screen = []
    for a in range(n_act):
        pol = fixed_action_policy(grid, lib, a, run.heights, run.probs)
        r = evaluate_policy(key, pol, _evaluators(cfg, key, None, chain=False,
                                                  walkers=cfg["fixed_action"]["screen_walkers"]),
                            **common)["closed_loop"]
        sct = r.sct_3g if np.isfinite(r.sct_3g) else np.inf
        screen.append((-r.completed_1km, r.falls, sct, a))
    best = min(screen)[3]
    pol = fixed_action_policy(grid, lib, best, run.heights, run.probs)
    return best, pol, {"library": "flat gains (FLAT_KP/KD), Table 6.2 bounds, "
                                  f"{n_act} actions (step size x heuristic w)",
                       "action": int(best),
                       "alpha_des_rad": float(np.asarray(lib.alpha_des)[best]),
                       "screen": [{"action": s[3], "completed_1km": -s[0], "falls": s[1]}
                                  for s in screen]}


def _compare_controllers(run: _Run, s: _Solved, hierarchical: dict, base_key: dict):
    """Stage 4: the robustness policy and the best fixed action on the thesis triple's
    terrain draws (one cached piece) -> (controllers, the fixed action's screening info)."""
    cfg = run.cfg
    k_cl, k_ch = _walk_keys(run)

    def compare():
        rob = evaluate_policy(k_cl, s.pols[-1], _evaluators(cfg, k_cl, k_ch), **_common(run, s))
        _, fixed_pol, fixed_info = _fixed_action(run, jax.random.fold_in(run.key, KEY_FIXED),
                                                 s.grid)
        fixed = evaluate_policy(k_cl, fixed_pol, _evaluators(cfg, k_cl, None, chain=False),
                                params=run.params, x0=run.x0, target_m=run.km)
        return {"robustness": closed_loop_entry(rob["closed_loop"]),
                "best_fixed_action": closed_loop_entry(fixed["closed_loop"]),
                "fixed_info": fixed_info}

    cmp = cached_phase(run.out / "phases", "controllers", {
        **base_key, "closed_loop": cfg["closed_loop"], "chain": cfg["chain"],
        "fixed_action": cfg["fixed_action"]}, compare, label="continuous controllers")
    return ({"hierarchical": hierarchical, "robustness": cmp["robustness"],
             "best_fixed_action": cmp["best_fixed_action"]}, cmp["fixed_info"])


def _answer(ctrl: dict) -> dict:
    """Item 3: the hierarchical controller against the robustness policy and the best fixed
    action, on SCT at their completion and falls."""
    h = ctrl["hierarchical"]
    out = {}
    for other in ("robustness", "best_fixed_action"):
        o = ctrl[other]
        ratio = (h["sct_3g"] / o["sct_3g"] if h["sct_3g"] and o["sct_3g"] else None)
        out[other] = {"sct_ratio_hierarchical_over_other": ratio,
                      "completed_1km": [h["completed_1km"], o["completed_1km"]],
                      "falls": [h["falls"], o["falls"]],
                      "speed_mps": [h["speed_mps"], o["speed_mps"]]}
    return out


def _targets(entries: list) -> dict:
    """The issue's done-when numbers on this run: which triples walk (>= 95 %), and for those
    the chain's speed/SCT gap and MFPT ratio."""
    walking = [i for i, e in enumerate(entries) if e["closed_loop"]["completed_1km"] >= COMPLETE]
    rel = []
    for i in walking:
        c, m = entries[i]["closed_loop"], entries[i]["chain"]
        sp = abs(m["speed_mps"] - c["speed_mps"]) / c["speed_mps"] if c["speed_mps"] else None
        sc = abs(m["sct_3g"] - c["sct_3g"]) / c["sct_3g"] if c["sct_3g"] else None
        ends = c["falls"]
        mf = None
        if ends >= MIN_ENDS and c["mfpt_steps"] and m["mfpt_steps"]:
            mf = m["mfpt_steps"] / c["mfpt_steps"]
        rel.append({"triple": i, "speed_rel": sp, "sct_rel": sc, "closed_loop_ends": ends,
                    "mfpt_ratio_chain_over_closed": mf,
                    "closed_loop_mfpt_bound": None if mf is not None else c["mfpt_ci95"][0]})
    ok = [r for r in rel if r["speed_rel"] is not None and r["sct_rel"] is not None
          and r["speed_rel"] <= CHAIN_REL_TOL and r["sct_rel"] <= CHAIN_REL_TOL]
    return {"walking_fraction": len(walking) / max(1, len(entries)),
            "thesis_triple_walks": 0 in walking, "walking_triples": walking,
            "chain_within_2pct": len(ok), "chain_gaps": rel}


def _spread(vals: dict) -> dict:
    return {k: {"mean": float(np.mean(v)), "sd": float(np.std(v, ddof=1)) if len(v) > 1
                else 0.0, "n_seeds": len(v)} for k, v in vals.items()}


def _timed(timings: dict, name: str, fn, *args):
    """``fn(*args)``, its wall time stored as ``timings[name]``."""
    t0 = time.perf_counter()
    r = fn(*args)
    timings[name] = time.perf_counter() - t0
    return r


def main(argv=None) -> dict:
    """Run the experiment (``--tiny``: the TINY settings, for tests)."""
    cfg, out = parse_config("continuous", __doc__.splitlines()[0], CONFIG, QUICK, argv,
                            tiny=TINY, rules=RULES)
    t_start = time.perf_counter()
    timings = {}
    run = _setup(cfg, out)
    triples, thesis_cols, curves = _triples(cfg)

    s = _timed(timings, "grid_and_policies_s", _grid_and_policies, run, triples)
    base_key = _base_key(run, s.grid)
    entries, walks = _timed(timings, "triples_s", _evaluate_triples, run, s, triples,
                            thesis_cols, base_key)
    controllers, fixed_info = _timed(timings, "controllers_s", _compare_controllers, run, s,
                                     entries[0]["closed_loop"], base_key)
    fig56 = _timed(timings, "fig5_6_s", _fig5_6, run, s, base_key)
    spread = _timed(timings, "spread_s", _seed_spread, run, s, base_key)

    sp = np.array([e["closed_loop"]["speed_mps"] or np.nan for e in entries])
    sc = np.array([e["closed_loop"]["sct_3g"] or np.nan for e in entries])
    ok = np.array([e["closed_loop"]["completed_1km"] >= COMPLETE for e in entries])
    lab, cen = operating_points(np.where(ok, sp, np.nan), np.where(ok, sc, np.nan))
    record = {
        "grid": {"states": int(s.grid.n_states), "recipe": _recipe(cfg)},
        "triples": entries, "controllers": controllers, "fig5_6": fig56, "spread": spread,
    }
    summary = {
        "experiment": "continuous", "quick": cfg["quick"], "sigma": cfg["sigma"],
        "record": record,
        "grid": {**s.grid_info, "axes_si": s.grid.to_dict(),
                 "successors_inside_box": s.succ.inside_fraction(run.probs)},
        "operating_points": {"n": int(cen.shape[0]), "centres": cen, "labels": lab,
                             "from": f"closed-loop walks of triples completing >= {COMPLETE}"},
        "fixed_action": fixed_info, "answer": _answer(controllers),
        "targets": _targets(entries),
        "timings_s": {**timings, "total": time.perf_counter() - t_start},
    }
    _fig6_1(out / "fig6_1_continuous.png", entries, walks, cen, cfg, run.km, curves)
    _plot_fig5_6(out / "fig5_6_continuous.png", fig56, cfg)
    write_json(out / "summary.json", summary)
    tt = summary["targets"]
    print(f"[continuous] {100 * tt['walking_fraction']:.0f} % of {len(entries)} triples walk "
          f"(>= {100 * COMPLETE:.0f} % of 1 km walks); thesis triple walks: "
          f"{tt['thesis_triple_walks']}; operating points {int(cen.shape[0])}")
    print(f"[continuous] wrote {out} in {summary['timings_s']['total']:.0f} s")
    return json.loads((out / "summary.json").read_text())


def _fig5_6(run: _Run, sol: _Solved, base_key: dict) -> dict:
    """The robustness policy's MFPT [steps] at each sigma (None: infinite) from four
    evaluators (module docstring); the closed loops' counted falls beside them. Each sigma is
    one cached piece (``<out>/phases/fig5_6_<i>.json``), so a stopped run resumes there."""
    cfg, fc = run.cfg, run.cfg["fig5_6"]
    key = jax.random.fold_in(run.key, KEY_FIG56)
    succ, op, out = sol.succ, sol.op, run.out
    sigmas = np.linspace(float(fc["start"]), float(fc["stop"]), int(fc["num"]))
    op_near = succ.operator("nearest", "stop")
    table = succ.table("stop")
    names = ("nearest_chain", "simplex_chain", "best_chain", "closed_loop_binned",
             "closed_loop_continuous")
    cols = {k: [] for k in names}
    detail = {"closed_loop_binned": [], "closed_loop_continuous": []}
    one = {"n_walkers": 1, "max_steps": 1}  # a chain's MFPT is exact: its walks are not used
    cl = {"n_walkers": int(fc["n_walkers"]), "max_steps": int(fc["max_steps"]),
          "off_grid": "nearest", "final_x": False}
    common = {"params": run.params, "x0": run.x0, "table": table, "successors": succ,
              "target_m": float("inf")}
    probs = np.stack([np.asarray(terrain.gaussian(float(sg), run.heights)) for sg in sigmas])
    solved = {}

    def policies(i):
        """(nearest, simplex) robustness policies at sigma i; the first sigma that is not
        cached solves every sigma at once (one batched VI per rule)."""
        if not solved:
            kw = {"gamma": cfg["gamma"], "tol": cfg["tol"], "table": table}
            solved["nearest"] = solve_robustness_sweep(
                succ, run.actions, probs, rule="nearest", operator=op_near, **kw)
            solved["simplex"] = solve_robustness_sweep(
                succ, run.actions, probs, operator=op, **kw)
        return solved["nearest"][i], solved["simplex"][i]

    for i, s in enumerate(sigmas):
        def one_sigma(i=i, s=s):
            near, simp = policies(i)
            k = jax.random.fold_in(key, i)
            r_near = evaluate_policy(k, near, [Chain(kind="tensor", **one)], **common)
            r = evaluate_policy(k, simp, [Chain(kind="interpolated", **one),
                                          Chain(kind="successor_lookup", **one),
                                          ClosedLoop(**cl)],
                                weights=sol.weights, operator=op, **common)
            r_c = evaluate_policy(jax.random.fold_in(k, 1), simp,
                                  [ClosedLoop(**cl, continuous_sigma=float(s))], **common)
            vals = (r_near["tensor"], r["interpolated"], r["successor_lookup"],
                    r["closed_loop"], r_c["closed_loop"])
            return {"mfpt": {n: _finite(v.mfpt_steps) for n, v in zip(names, vals, strict=True)},
                    "detail": {n: {"falls": v.falls, "steps": v.steps,
                                   "mfpt_ci95": [_finite(x) for x in v.mfpt_ci95],
                                   "mfpt_method": v.mfpt_method}
                               for n, v in (("closed_loop_binned", r["closed_loop"]),
                                            ("closed_loop_continuous", r_c["closed_loop"]))}}

        piece = cached_phase(out / "phases", f"fig5_6_{i:02d}", {
            **base_key, "fig5_6": fc, "sigma_i": float(s)}, one_sigma,
            label=f"continuous fig 5.6 sigma {i}")
        for name in names:
            cols[name].append(piece["mfpt"][name])
        for name in detail:
            detail[name].append(piece["detail"][name])
        print(f"[continuous] fig 5.6 sigma {s:.5f} m: MFPT nearest {cols['nearest_chain'][-1]}"
              f", simplex {cols['simplex_chain'][-1]}, successor lookup "
              f"{cols['best_chain'][-1]}, closed loop {cols['closed_loop_binned'][-1]} / "
              f"{cols['closed_loop_continuous'][-1]} (binned / Gaussian)")
    return {"sigma_m": [float(v) for v in sigmas], **cols, "best_chain_kind": "successor_lookup",
            "closed_loop_detail": detail,
            "null_means": "infinite (the chain never ends: no terrain height in the support "
                          "makes it fall) or, for the closed loop, no fall seen (the "
                          "detail's mfpt_ci95 gives the 95 % lower bound)"}


def _finite(v):
    return float(v) if v is not None and np.isfinite(v) else None


def _seed_spread(run: _Run, sol: _Solved, base_key: dict) -> dict:
    """The headline closed-loop numbers over ``spread.n_seeds`` terrain seeds: the thesis
    triple's and the robustness policy's speed, SCT and completion (``spread.n_walkers``
    walkers), and with ``spread.fig6_1_walkers`` walkers per triple the Fig. 6.1 points'
    per-triple sd (mean over triples), walking fraction and operating-point count. Each seed
    is one cached piece (``<out>/phases/spread_<seed>.json``)."""
    cfg, pols, common = run.cfg, sol.pols, _common(run, sol)
    key, out = jax.random.fold_in(run.key, KEY_SPREAD), run.out
    sc = cfg["spread"]
    vals = {k: [] for k in ("thesis_triple.speed_mps", "thesis_triple.sct_3g",
                            "thesis_triple.completed_1km", "robustness.speed_mps",
                            "robustness.sct_3g", "robustness.completed_1km",
                            "fig6_1.n_operating_points", "fig6_1.walking_fraction")}
    pts = []
    n_fig = int(sc["fig6_1_walkers"])
    if n_fig == 0:
        del vals["fig6_1.n_operating_points"], vals["fig6_1.walking_fraction"]
    for seed in range(int(sc["n_seeds"])):
        def one_seed(seed=seed):
            k = jax.random.fold_in(key, seed)
            got = {}
            for b, name in ((0, "thesis_triple"), (len(pols) - 1, "robustness")):
                r = evaluate_policy(k, pols[b], _evaluators(cfg, k, None, chain=False,
                                                            walkers=sc["n_walkers"]),
                                    **common)["closed_loop"]
                got[name] = [r.speed_mps, r.sct_3g, r.completed_1km]
            row = [] if n_fig else None
            for pol in pols[:-1] if n_fig else ():
                r = evaluate_policy(k, pol, _evaluators(cfg, k, None, chain=False,
                                                        walkers=n_fig),
                                    **common)["closed_loop"]
                row.append((r.speed_mps, r.sct_3g, r.completed_1km))
            return {"controllers": got, "fig6_1": row}

        # numbers only: from_jsonable gives back the NaN / inf that the JSON file holds as
        # null / 1e308, so a resumed run reads the values it first computed
        piece = from_jsonable(cached_phase(out / "phases", f"spread_{seed}", {
            **base_key, "spread": sc, "closed_loop": cfg["closed_loop"], "seed_i": seed},
            one_seed, label=f"continuous spread seed {seed}"))
        for name, (speed, sct, done) in piece["controllers"].items():
            vals[f"{name}.speed_mps"].append(speed)
            vals[f"{name}.sct_3g"].append(sct)
            vals[f"{name}.completed_1km"].append(done)
        if n_fig == 0:
            continue
        a = np.array(piece["fig6_1"], np.float64)
        ok = a[:, 2] >= COMPLETE
        _, cen = operating_points(np.where(ok, a[:, 0], np.nan), np.where(ok, a[:, 1], np.nan))
        vals["fig6_1.n_operating_points"].append(int(cen.shape[0]))
        vals["fig6_1.walking_fraction"].append(float(ok.mean()))
        pts.append(a)
    out = _spread(vals)
    if len(pts) > 1:
        p = np.stack(pts)  # [seeds, B, 3]
        out["fig6_1.point_sd_speed_mps"] = {"mean": float(np.nanmean(np.nanstd(p[..., 0], 0,
                                                                                ddof=1))),
                                            "sd": None, "n_seeds": len(pts)}
        out["fig6_1.point_sd_sct_3g"] = {"mean": float(np.nanmean(np.nanstd(p[..., 1], 0,
                                                                              ddof=1))),
                                         "sd": None, "n_seeds": len(pts)}
    return out


def _fig6_1(path: Path, entries, walks, centres, cfg, km, curves=None):
    """Fig. 6.1 on the continuous model: one point per triple (closed loop), filled when its
    walks completed, open (labelled with how far its walks got) when they fell; the same
    policies' successor-lookup chain (dots), the thesis pipeline's nearest-bin chain points
    (grey triangles) and ch6's single-step curves at Table 6.1 beside them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5.5))
    for name, style in (("printed", "k--"), ("tuned", "C2-"), ("flat", "C7:")):
        c = (curves or {}).get(name)
        if c is None:
            continue
        ok = ~np.asarray(c["fallen"], bool)
        if ok.any():
            ax.plot(np.asarray(c["speed"])[ok], np.asarray(c["sct_thesis_3g"])[ok], style,
                    lw=1, label=f"single step at Table 6.1, {name} bounds")
    tp = [e["thesis_pipeline"] for e in entries if e["thesis_pipeline"]
          and e["thesis_pipeline"]["chain_completed_1km"] > 0]
    if tp:
        ax.scatter([t["chain_speed_mps"] for t in tp], [t["chain_sct_3g"] for t in tp],
                   marker="v", s=18, color="0.6",
                   label="as in the thesis: ch6's nearest-bin chain walks (its grid)")
    done = [e for e in entries if e["closed_loop"]["completed_1km"] >= COMPLETE]
    failed = [(e, wk) for e, wk in zip(entries, walks, strict=True)
              if e["closed_loop"]["completed_1km"] < COMPLETE and e["closed_loop"]["speed_mps"]]
    if done:
        ax.scatter([e["closed_loop"]["speed_mps"] for e in done],
                   [e["closed_loop"]["sct_3g"] for e in done], s=30, color="C0",
                   label=f"closed loop, continuous model: >= {100 * COMPLETE:.0f} % of "
                         f"{km:g} m walks completed ({len(done)} triples)")
        ax.scatter([e["chain"]["speed_mps"] for e in done], [e["chain"]["sct_3g"] for e in done],
                   s=8, color="k", marker=".", label="the same policies' successor-lookup chain")
    if failed:
        ax.scatter([e["closed_loop"]["speed_mps"] for e, _ in failed],
                   [e["closed_loop"]["sct_3g"] for e, _ in failed], s=40, facecolors="none",
                   edgecolors="C3", label=f"closed loop, walks fell ({len(failed)} triples; "
                                          "label: median distance reached)")
        for e, wk in failed:
            ax.annotate(f"{np.median(wk['distance_m']):.0f} m",
                        (e["closed_loop"]["speed_mps"], e["closed_loop"]["sct_3g"]),
                        fontsize=6, color="C3", xytext=(3, 3), textcoords="offset points")
    if len(centres):
        c = np.asarray(centres).reshape(-1, 2)
        ax.plot(c[:, 0], c[:, 1], "*", ms=14, mfc="none", mec="C1",
                label=f"operating points ({c.shape[0]}, complete linkage 0.05 / 0.05)")
    ths = entries[0]["closed_loop"]
    if ths["speed_mps"]:
        ax.plot(ths["speed_mps"], ths["sct_3g"], "D", ms=8, mfc="none", mec="C2",
                label="thesis triple (1, 1.25, 0.0325)")
    ax.set_xlabel("mean speed [m/s]")
    ax.set_ylabel("SCT = E / (3 g D)  (thesis normalisation)")
    quick = " [quick: coarse grid]" if cfg["quick"] else ""
    ax.set_title(f"Fig. 6.1 on the continuous model: {len(entries)} weight triples, sigma = "
                 f"{cfg['sigma']} m,\nsimplex policies on a walk-fitted grid{quick}", fontsize=9)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _plot_fig5_6(path: Path, f: dict, cfg):
    """Fig. 5.6 on the continuous model; an infinite MFPT is drawn as an up arrow at the top."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    s = np.asarray(f["sigma_m"])
    finite_all = [v for k in ("nearest_chain", "simplex_chain", "best_chain",
                              "closed_loop_binned", "closed_loop_continuous")
                  for v in f[k] if v is not None]
    top = 10 * max(finite_all) if finite_all else 1e6
    styles = {"nearest_chain": ("o-", "nearest chain (thesis binning)"),
              "simplex_chain": ("s-", "simplex chain"),
              "best_chain": ("^-", "successor-lookup chain"),
              "closed_loop_binned": ("x--", "closed loop, binned heights"),
              "closed_loop_continuous": ("+--", "closed loop, untruncated Gaussian")}
    for i, (k, (st, lab)) in enumerate(styles.items()):
        v = np.array([np.nan if x is None else x for x in f[k]], float)
        detail = (f.get("closed_loop_detail") or {}).get(k)
        bound = np.array([d.get("mfpt_method") == "censored_bound" for d in detail]
                         if detail else [False] * len(s))
        if bound.any():
            lab += " (open triangles: no fall seen, 95 % lower bound)"
        line = ax.plot(s, v, st, ms=5, label=lab)[0]
        if bound.any():
            ax.plot(s[bound], v[bound], "^", ms=9, mfc="none", mec=line.get_color())
        inf = np.isnan(v)
        if inf.any():
            ax.plot(s[inf], np.full(inf.sum(), top * (1 + 0.15 * i)), "^",
                    color=line.get_color(), ms=7)
    ax.set_yscale("log")
    ax.axhline(top, color="0.8", lw=0.8)
    ax.text(s.min(), top * 1.05, "triangles at the top: MFPT = infinite (chains: the 1e-4 "
            "cutoff leaves no falling height; closed loop: no fall seen)", fontsize=6)
    ax.plot([0.01], [1e3], "k*", ms=10, label="thesis: ~1e3 steps at sigma = 0.01 m")
    ax.set_xlabel("terrain roughness sigma [m]")
    ax.set_ylabel("MFPT [steps]")
    quick = " [quick]" if cfg["quick"] else ""
    ax.set_title(f"Fig. 5.6 on the continuous model: robustness policy (Eq. 5.3, chapter-6 "
                 f"actions),\nwalk-fitted grid{quick}", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def report_rows(s: dict) -> list[dict]:
    """The reported numbers of this experiment's ``summary.json`` (rows of
    :mod:`compassgait.rows`, for ``summary.md`` and ``record.json``)."""
    rows = Rows("continuous")
    row = rows.row
    continuous_rows(row, s)
    return rows.rows


def continuous_rows(row, s: dict) -> None:
    """The continuous-model headline: the thesis triple and the sweep walked by the true
    walker, the controllers compared on the same terrain, and the targets."""
    rec = s.get("record") or {}
    tr = rec.get("triples") or []
    tgt = s.get("targets") or {}
    ex = ("results_continuous",)
    row("policy grid states (walk-fitted)", get_path(rec, "grid.states"),
        note=str(get_path(rec, "grid.recipe", "")))
    if tr:
        c, m = tr[0]["closed_loop"], tr[0]["chain"]
        tp = tr[0].get("thesis_pipeline") or {}
        row("thesis triple: 1 km walks completed on the continuous model",
            {"closed_loop": c["completed_1km"], "successor_lookup_chain": m["completed_1km"],
             "as_in_the_thesis_chain": tp.get("chain_completed_1km"),
             "as_in_the_thesis_closed_loop": tp.get("closed_loop_completed_1km")},
            thesis="yes (> 1 km)", explained_in=ex)
        row("thesis triple: falls, grid exits, walkers (closed loop)",
            {"falls": c["falls"], "grid_exits": c["grid_exits"], "walkers": c["walkers"]},
            note="grid exits walk on (nearest-edge lookup); MFPT counts falls")
        for k, lab in (("speed_mps", "mean speed [m/s]"), ("sct_3g", "SCT (3g)")):
            row(f"thesis triple: {lab}, closed loop / chain",
                {"closed_loop": c[k], "chain": m[k]}, thesis_text="Fig. 6.1 (not tabulated)")
        row("thesis triple: MFPT [steps], closed loop (95 % interval) / chain",
            {"closed_loop": c["mfpt_steps"], "ci95": c["mfpt_ci95"],
             "method": c["mfpt_method"], "chain": m["mfpt_steps"]},
            thesis=1e3, thesis_text="~1e3 steps (ch. 5)", explained_in=ex)
    row("weight triples walking (>= 95 % of 1 km walks), fraction",
        tgt.get("walking_fraction"), note=f"of {len(tr)} triples", explained_in=ex)
    row("walking triples whose chain speed and SCT are within 2 %",
        tgt.get("chain_within_2pct"), note=f"of {len(tgt.get('walking_triples') or [])}")
    row("distinct operating points on the continuous model", get_path(s, "operating_points.n"),
        thesis=3, note="closed-loop walks of the walking triples, 0.05 / 0.05 linkage",
        explained_in=ex)
    for name, c in (rec.get("controllers") or {}).items():
        row(f"controller {name}: completed, falls, speed, SCT (3g), MFPT",
            {"completed_1km": c["completed_1km"], "falls": c["falls"],
             "speed_mps": c["speed_mps"], "sct_3g": c["sct_3g"], "mfpt_steps": c["mfpt_steps"]},
            note="same terrain draws for every controller")
    f = rec.get("fig5_6") or {}
    if f.get("sigma_m"):
        for k in ("nearest_chain", "simplex_chain", "best_chain", "closed_loop_binned",
                  "closed_loop_continuous"):
            row(f"Fig. 5.6 robustness MFPT [steps], {k.replace('_', ' ')}",
                ["inf" if v is None else v for v in f[k]],
                note=f"sigma {f['sigma_m'][0]:.4g}..{f['sigma_m'][-1]:.4g} m; inf: no end")
    for k, v in (rec.get("spread") or {}).items():
        row(f"spread over seeds: {k}", {"mean": v["mean"], "sd": v["sd"]},
            note=f"{v['n_seeds']} seeds")


__all__ = [
    "CONFIG", "QUICK", "RULES", "TINY", "continuous_rows", "main", "report_rows",
]


if __name__ == "__main__":
    main()
