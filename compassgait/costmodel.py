"""Predicted wall time of each ``compassgait reproduce`` phase, and ``--budget-minutes``.

**The model.** Each experiment's time is a fixed part (imports, compilation, figures) plus a
sum over its pieces of *work units × seconds per unit*; the units are read from the experiment's
resolved config (grid size from ``grid_stride``, GA runs × generations × offspring × test
states, weight triples × state-action pairs, walkers × steps ...). The per-unit rates are
**measured on this project's 2-core CPU machine** (:data:`RATES`, each with its source: a
benchmark at full size in ``docs/performance.md`` where one exists, else the per-piece times
of a ``compassgait reproduce --quick`` run, ``timings_s`` / ``*_seconds`` in its
``summary.json`` files). Since 2026-12-17 the rates come from the full-resolution run #3
(``docs/results.md``) and that day's benchmarks; the model then predicts 27.2 min for the
thesis's settings against 25.5 min measured. The prediction is an upper-bound-leaning
estimate (walks are costed at their step caps or one km, GA runs at the measured mean of 42
generations), ±30 % on a quiet machine and worse on a shared one; a measured run's
``record.json`` is the real number.

**The budget.** :data:`LEVELS` is a ladder of settings from the thesis's (level 0) down to
``--quick``; :func:`choose` predicts each level's total and picks the first (largest) that
fits in the budget, and :func:`explain` says what it chose and why. The knobs, in the order
they are given up: closed-loop and chain walkers (statistics only), the chapter-6 grid's X4
resolution, then X1/X3, GA seeds, the chapter-5 grid; the 41 weight triples and the three
chapter-6 action sets are kept at every full level.
"""

from __future__ import annotations

import math

from compassgait._validate import require_number
from compassgait.experiment import apply_overrides, deep_update
from compassgait.mdp.grid import Grid

RATES = {
    # GA generation = n_offspring x n_test_states steps; pooled 55-point sweep 389,450 steps
    # in 14.1 s after compilation (optimize_throughput, 2026-12-17, docs/performance.md)
    "ga_steps_per_s": 27000.0,
    "ga_mean_generations": 42.0,  # full ch3 sweep: mean 42, max 68 (docs/performance.md)
    # one tuner descent 32,010 steps in 11.9 s (optimize_throughput, 2026-12-17); 640 steps
    # per iteration
    "descent_steps_per_s": 2700.0,
    "descent_steps_per_iteration": 640.0,
    # Adam tuner: 40 iterations in 13 s for one state (docs/results.md, gradient tuner)
    "gradient_s_per_iteration": 0.33,
    # full ch6 tables in full run #3 (2026-12-17): 54 / 54 / 99 actions in 133 / 105 / 230 s,
    # 1.385 M + 1.385 M + 2.539 M pairs -> 11.4k pairs/s incl. writing
    "table_pairs_per_s": 12000.0,
    "table_fixed_s": 10.0,  # compile + write; quick ch5 table (18 k pairs) took 13.4 s
    # ch6 VI in full run #3: 41 triples in 158 s (54 actions) and 192 s (99 actions), i.e.
    # 3.9 s / 1.385 M pairs and 4.7 s / 2.539 M pairs per triple
    "vi_s_per_pair_triple": 2.2e-6,
    # ch5 12-sigma batched VI + MFPT: 17.0 s on 25,651 x 9 (full run #3, sweep_seconds)
    "sigma_vi_s_per_pair": 17.0 / (12 * 25651 * 9),
    # ch5 async on-trajectory VI: 200 k steps in 2.6 s (quick ch5 summary async.seconds)
    "async_s_per_step": 1.3e-5,
    # ch5 chain Monte Carlo: 200 walkers x 50 k step cap in 5.9 s (quick ch5 walk.seconds)
    "ch5_walker_steps_per_s": 1.7e6,
    # ch6 chain walks with recorded successors: 41 triples x 500 walkers per action set in
    # 65-66 s (full run #3 chain_seconds)
    "chain_walker_steps_per_s": 4.7e5,
    "steps_per_km": 1477.0,  # quick ch6: the thesis triple's chain walk, steps per 1 km
    # ch6 closed loop, incl. the per-operating-point walkers and MFPTs of "where the grid
    # decides" (full run #3: walks_* minus VI and chain walks, ~160 s in all)
    "closed_loop_walker_steps_per_s": 7.3e3,
    # learning loop: 15.2 s on the full grid in run #3 (15,808 steps to the stopping rule),
    # written as its 701-state equivalent under sqrt(states) scaling (its length is set by
    # the stopping rule, not a cap)
    "learn_quick_s": 15.2 / math.sqrt(25651 / 701),
    "learn_quick_states": 701.0,
    # fixed parts per experiment (imports, compile, figures), from the quick run's totals
    # minus its pieces
    # (ch3: the GA's compilation, ~25 s in full run #3's 40 s)
    "fixed_s": {"seed_spread": 0.0, "ch3_genetic": 25.0, "ch4_heuristic": 30.0,
                "ch5_robustness": 10.0,
                "ch6_walking": 30.0, "continuous": 40.0},
    # continuous: the walk-fitted grid's states against the product p of its X2..X4
    # refinement of Table 5.1's spacing (refine / base stride), base stride 2: 9,793 at
    # p = 1/4 (quick), 47,312 at p = 2 (refine (4, 2, 2)), 162,130 at p = 16 (refine
    # (8, 4, 4)); least squares in log-log -> states = 10,370 (4 p)^0.675
    "fitted_states_quarter": 10370.0,
    "fitted_states_exponent": 0.675,
    # simplex operator: ~5 successor entries per nearest one, VI cost per pair x triple
    "simplex_vi_factor": 5.0,
}
"""Seconds per work unit on the 2-core CPU machine, with the measurement each comes from."""

_CH6_FEWER = ["chain_walk.n_walkers=250", "closed_loop.n_walkers=32",
              "closed_loop.sweep_walkers=4"]
_CONT_FEWER = ["chain.n_walkers=250", "spread.n_walkers=10", "fig5_6.n_walkers=4"]
LEVELS: tuple[tuple[str, dict], ...] = (
    ("thesis settings", {}),
    ("fewer walkers", {"ch6_walking": _CH6_FEWER, "continuous": _CONT_FEWER}),
    ("ch6 grid X4 every other value (14,251 states), continuous grid refine (2, 2, 2)",
     {"ch6_walking": _CH6_FEWER + ["grid_stride=[1, 1, 1, 2]"],
      "continuous": _CONT_FEWER + ["grid.refine=[2, 2, 2]"]}),
    ("ch6 grid strides (2, 1, 2, 2) (4,001 states), 3 GA seeds, continuous refine (2, 2, 2)"
     " and 3 spread seeds",
     {"ch3_genetic": ["n_seeds=3"], "ch4_heuristic": ["second_ga.n_seeds=2"],
      "ch6_walking": _CH6_FEWER + ["grid_stride=[2, 1, 2, 2]"],
      "continuous": _CONT_FEWER + ["grid.refine=[2, 2, 2]", "spread.n_seeds=3"]}),
    ("ch6 grid strides (2, 2, 2, 2) (2,001 states), ch5 grid stride 2, 2 GA seeds,"
     " continuous refine (2, 1, 1) and 3 spread seeds",
     {"ch3_genetic": ["n_seeds=2"], "ch4_heuristic": ["second_ga.n_seeds=1"],
      "ch5_robustness": ["grid_stride=2"],
      "ch6_walking": _CH6_FEWER + ["grid_stride=[2, 2, 2, 2]"],
      "continuous": _CONT_FEWER + ["grid.refine=[2, 1, 1]", "spread.n_seeds=3"]}),
)
"""(label, {experiment: --set overrides on its full CONFIG}), largest first; after the last
comes ``--quick``."""


def n_states(stride) -> int:
    """States of the Table 5.1 grid with these strides (+ the fall state)."""

    return int(Grid.strided(stride).n_states)


def _ga_steps(n_runs, max_generations, n_offspring, n_test_states, n_validation) -> float:
    gens = min(float(max_generations), RATES["ga_mean_generations"])
    return n_runs * (gens * n_offspring * n_test_states + n_validation)


def predict(name: str, cfg: dict) -> dict[str, float]:
    """Predicted seconds of each piece of experiment ``name`` with resolved config ``cfg``."""
    r = RATES
    p = {"fixed": r["fixed_s"][name]}
    if name == "ch3_genetic":
        p["ga"] = _ga_steps(cfg["n_ratios"] * cfg["n_seeds"], cfg["max_generations"],
                            cfg["n_offspring"], cfg["n_test_states"],
                            cfg["n_validation"]) / r["ga_steps_per_s"]
    elif name == "ch4_heuristic":
        off = 50  # ch4's GA runs use ch3's defaults: 50 offspring
        p["selection_pressure"] = cfg["sel_generations"] * off * 3 / r["ga_steps_per_s"]
        n_states_ = len(cfg["states"])
        p["descent"] = (cfg["descent_iterations"] * r["descent_steps_per_iteration"]
                        * n_states_ / r["descent_steps_per_s"])
        p["gradient"] = cfg["gradient_iterations"] * n_states_ * r["gradient_s_per_iteration"]
        g = cfg["second_ga"]
        p["second_ga"] = _ga_steps(g["n_ratios"] * g["n_seeds"], g["max_generations"], off,
                                   g["n_test_states"], g["n_validation"]) / r["ga_steps_per_s"]
    elif name == "ch5_robustness":
        pairs = n_states(cfg["grid_stride"]) * 9
        p["table"] = r["table_fixed_s"] + pairs / r["table_pairs_per_s"]
        p["sigma_sweep"] = cfg["sigmas"]["num"] * pairs * r["sigma_vi_s_per_pair"]
        p["async"] = cfg["async"]["n_steps"] * r["async_s_per_step"]
        p["walk"] = cfg["walk"]["n_walkers"] * cfg["walk"]["max_steps"] / r[
            "ch5_walker_steps_per_s"]
    elif name == "ch6_walking":
        s = n_states(cfg["grid_stride"])
        n_steps = 9 if cfg.get("step_sizes_deg") is None else len(cfg["step_sizes_deg"])
        a = len(cfg["heuristic_weights"]) * n_steps
        sets = [a, a] + ([cfg["fine_weights"] * n_steps] if cfg["fine_weights"] > 0 else [])
        triples = 1 + cfg["sweep"]["n_random"]
        walk_steps = min(cfg["chain_walk"]["max_steps"],
                         r["steps_per_km"] * cfg["km_m"] / 1000.0)
        cl_steps = min(cfg["closed_loop"]["max_steps"], r["steps_per_km"] * cfg["km_m"] / 1000.0)
        cw, cl = cfg["chain_walk"]["n_walkers"], cfg["closed_loop"]
        p["tune"] = 5.0 + 2 * cfg["tune"]["max_iterations"] * r["descent_steps_per_iteration"] \
            / r["descent_steps_per_s"]
        p["tables"] = sum(r["table_fixed_s"] + s * ai / r["table_pairs_per_s"] for ai in sets)
        p["vi"] = sum(triples * s * ai * r["vi_s_per_pair_triple"] for ai in sets)
        p["chain_walks"] = (len(sets) * triples + 1) * cw * walk_steps / r[
            "chain_walker_steps_per_s"]
        cl_ws = (len(sets) * 2 + 1) * cl["n_walkers"] * cl_steps \
            + triples * cl["sweep_walkers"] * cl_steps
        p["closed_loop"] = cl_ws / r["closed_loop_walker_steps_per_s"]
        p["learn"] = r["learn_quick_s"] * math.sqrt(s / r["learn_quick_states"])
    elif name == "continuous":
        n_steps = 9 if cfg.get("step_sizes_deg") is None else len(cfg["step_sizes_deg"])
        a = len(cfg["heuristic_weights"]) * n_steps
        b = 2 + cfg["n_random"]  # triples + the robustness cost
        g = cfg["grid"]
        base = n_states(g["base_stride"])
        eff = math.prod(f / s_ for f, s_ in zip(g["refine"], g["base_stride"][1:],
                                                strict=True))
        fitted = r["fitted_states_quarter"] * (4.0 * eff) ** r["fitted_states_exponent"]
        km_steps = r["steps_per_km"] * cfg["km_m"] / 1000.0
        cl, fc, sp = cfg["closed_loop"], cfg["fig5_6"], cfg["spread"]
        vi = r["vi_s_per_pair_triple"] * r["simplex_vi_factor"]
        p["successors"] = 2 * r["table_fixed_s"] + (base + fitted) * a / r["table_pairs_per_s"]
        p["vi"] = b * (base + fitted) * a * vi + 2 * fc["num"] * fitted * a * vi
        walker_steps = (b * g["n_walkers"] * g["max_steps"]
                        + (b + 1) * cl["n_walkers"] * min(cl["max_steps"], km_steps)
                        + a * cfg["fixed_action"]["screen_walkers"] * km_steps
                        + 2 * fc["num"] * fc["n_walkers"] * fc["max_steps"]
                        + sp["n_seeds"] * b * sp["n_walkers"] * km_steps)
        p["closed_loop"] = walker_steps / r["closed_loop_walker_steps_per_s"]
        p["chains"] = b * cfg["chain"]["n_walkers"] * km_steps / r["chain_walker_steps_per_s"]
    elif name == "seed_spread":
        # ch3 and ch4 once per seed, compiled already (same process): their pieces without
        # the fixed part; inside reproduce one seed is its own ch3/ch4 (reused)
        mode_quick = bool(cfg.get("quick"))
        per_seed = sum(v for n in ("ch3_genetic", "ch4_heuristic")
                       for k, v in predict(n, resolved_config(n, mode_quick)).items()
                       if k != "fixed")
        p["seeds"] = max(0, len(cfg["seeds"]) - 1) * per_seed
    else:
        raise ValueError(f"experiment {name!r}: no cost model")
    return p


def resolved_config(name: str, quick: bool, tiny: bool = False,
                    overrides: list[str] | None = None) -> dict:
    """The config experiment ``name`` will run with (CONFIG, + QUICK/TINY, + overrides)."""
    import importlib

    m = importlib.import_module(f"compassgait.experiments.{name}")
    cfg = m.CONFIG
    if quick or tiny:
        cfg = deep_update(cfg, m.QUICK)
    if tiny:
        cfg = deep_update(cfg, getattr(m, "TINY", {}))
    # the experiments record the mode in their config.json as "quick" (tiny runs are quick)
    return {**apply_overrides(cfg, overrides or []), "quick": bool(quick or tiny)}


def predict_total(names, quick: bool, tiny: bool = False,
                  overrides: dict | None = None) -> dict[str, float]:
    """Predicted seconds per experiment (sum of its pieces)."""
    return {n: sum(predict(n, resolved_config(n, quick, tiny, (overrides or {}).get(n)))
                   .values()) for n in names}


def choose(budget_s: float, names) -> dict:
    """The largest :data:`LEVELS` entry (or quick) whose predicted total fits ``budget_s``.

    Returns {"level", "label", "quick", "overrides", "predicted_s", "fits", "ladder"}: the
    ladder lists every level's predicted total, so the choice can be checked.
    """

    require_number("--budget-minutes", budget_s / 60.0, lo=0.0, lo_open=True)
    ladder = []
    for i, (label, ov) in enumerate(LEVELS):
        per = predict_total(names, False, overrides=ov)
        ladder.append({"level": i, "label": label, "quick": False, "overrides": ov,
                       "predicted_s": per})
    per = predict_total(names, True)
    ladder.append({"level": len(LEVELS), "label": "--quick settings", "quick": True,
                   "overrides": {}, "predicted_s": per})
    for step in ladder:
        if sum(step["predicted_s"].values()) <= budget_s:
            return {**step, "fits": True, "budget_s": budget_s, "ladder": ladder}
    return {**ladder[-1], "fits": False, "budget_s": budget_s, "ladder": ladder}


def explain(choice: dict) -> str:
    """What :func:`choose` picked and why (printed by ``reproduce --budget-minutes``)."""
    lines = [f"budget {choice['budget_s'] / 60:.1f} min; predicted totals (cost model, "
             "compassgait/costmodel.py, 2-core CPU rates):"]
    for step in choice["ladder"]:
        mark = "->" if step["level"] == choice["level"] else "  "
        tot = sum(step["predicted_s"].values())
        lines.append(f" {mark} level {step['level']} {step['label']}: {tot / 60:.1f} min ("
                     + ", ".join(f"{n} {v / 60:.1f}" for n, v in step["predicted_s"].items())
                     + ")")
    if choice["fits"]:
        lines.append(f"chose level {choice['level']} ({choice['label']}): the largest that "
                     "fits" + ("" if choice["level"] else " — the thesis's own settings"))
    else:
        lines.append("nothing fits; running the smallest (--quick) settings anyway")
    return "\n".join(lines)


__all__ = ["LEVELS", "RATES", "choose", "explain", "n_states", "predict", "predict_total",
           "resolved_config"]
