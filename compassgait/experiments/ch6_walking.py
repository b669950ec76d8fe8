"""Chapter 6: the hierarchical walking controller — learned, walked (chain and closed loop) and
plotted (Fig. 6.1 weight sweep, operating-point clusters, learning loop, animation).

Phases (each cached under <out>/phases/ or as a table file, so a rerun skips finished work):
1. tune: the Table 6.1 descent (ramped profile; reused from ch4's summary when given) and a
   flat-profile descent; single-step tradeoff curves at Table 6.1.
2. tables: 9 step sizes x 6 heuristic weights with the printed Table 6.2 bounds, the same
   with the tuned bounds, and a finer weight set (``fine_weights``) with the printed bounds.
3. per table: one vmapped VI solve over the thesis triple + ``sweep.n_random`` random
   (W_R, W_E, W_S) in [0, 1]^3; 1 km chain walks (a) for every triple; closed-loop walks (b)
   for the thesis triple ('stop' and 'nearest' off-grid modes); chain MFPT vs the Monte
   Carlo (censored) MFPT of (b); operating-point clusters.
4. the thesis's on-trajectory learning loop (ten consecutive 1 km walks within 5 %).
5. figures: fig6_1_energy_speed.png, learning_loop.png, walk.gif, state_trajectory.png.

    python experiments/ch6_walking.py [--quick] [--set sweep.n_random=8] [--out DIR]
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import numpy as np

from compassgait import terrain, thesis
from compassgait.analysis.animation import animate_walk, plot_state_trajectory
from compassgait.cache import cached_phase, key_hash
from compassgait.closed_loop import run_closed_loop
from compassgait.control.heuristic import heuristic_actions
from compassgait.experiment import parse_config
from compassgait.io import JSON_INF, write_json
from compassgait.mdp import build_table
from compassgait.mdp.grid import Grid
from compassgait.model.params import ModelParams
from compassgait.rows import Rows, fmt_value, get_path
from compassgait.thesis_pipeline import learn_and_walk, sweep_action_set, tune_at_table_6_1

ANIMATION_KEY = 5
"""PRNG seed of the animated closed-loop walk."""

CONFIG = {
    "seed": 0,
    "grid_stride": [1, 1, 1, 1],  # per axis (X1..X4); 1 = the full Table 5.1 grid
    "max_step_time_s": 5.0,
    "chunk_size": 65536,
    "sigma": 0.01,
    "weights": list(thesis.TRADEOFF_WEIGHTS),  # (W_R, W_E, W_S) of the thesis's walk
    "step_sizes_deg": None,  # None = the 9 of Table 5.1
    # True: the 3 step sizes of the appendix's walking-table script instead
    # (thesis.APPENDIX_STEP_SIZES_DEG; step_sizes_deg must then stay None)
    "appendix_step_sizes": False,
    "heuristic_weights": list(thesis.HEURISTIC_WEIGHTS),
    "fine_weights": 11,  # finer action set: linspace(0, 1, n) (0 = skip)
    "tune": {"max_iterations": 50, "ch4_summary": "results/ch4_heuristic/summary.json"},
    "sweep": {"n_random": 40, "batch_size": 2},
    "km_m": 1000.0,
    "chain_walk": {"n_walkers": 500, "max_steps": 6000},
    # op_walkers: closed-loop walkers per operating point and off-grid rule ("where the grid
    # decides the answer"; 0 = skip)
    "closed_loop": {"n_walkers": 64, "max_steps": 4000, "sweep_walkers": 8, "op_walkers": 16},
    "learn": {"max_steps": 4_000_000, "max_km": 2000},
    "animation": {"steps": 12, "fps": 20},
}
QUICK = {
    "grid_stride": [3, 3, 3, 2],
    "max_step_time_s": 2.0,
    "tune": {"max_iterations": 5},
    "sweep": {"n_random": 16, "batch_size": 4},
    "chain_walk": {"n_walkers": 200, "max_steps": 4000},
    "closed_loop": {"n_walkers": 8, "max_steps": 3000, "sweep_walkers": 2, "op_walkers": 4},
    "learn": {"max_steps": 1_000_000},
    "animation": {"steps": 8, "fps": 15},
}
TINY = {  # for tests of reproduce: seconds, not minutes
    "grid_stride": [6, 3, 4, 4], "max_step_time_s": 1.5, "chunk_size": 512,
    "step_sizes_deg": [25.0, 30.0], "heuristic_weights": [0.0, 1.0], "fine_weights": 3,
    "tune": {"max_iterations": 1, "ch4_summary": None},
    "sweep": {"n_random": 2, "batch_size": 3}, "km_m": 20.0,
    "chain_walk": {"n_walkers": 8, "max_steps": 100},
    "closed_loop": {"n_walkers": 2, "max_steps": 60, "sweep_walkers": 1, "op_walkers": 1},
    "learn": {"max_steps": 20_000, "max_km": 100}, "animation": {"steps": 2, "fps": 5},
}

THESIS = {
    "normalization": "thesis_3g (E / (3 g D))",
    "walk_length_m": 1000.0,
    "n_operating_points": 3,
    "lumping_tolerance": {"speed_mps": 0.05, "sct": 0.05},
    "n_actions": 54,
    "n_control_sets": 6,
    "table_6_2_bounds": [1.75, 6.27, 0.75, 2.29, 0.90, 1.35],
    "statement": "three operating points, 'somewhat inferior' to the tuned single-step curve, "
                 "speed range similar to it, much wider than the flat (no gain schedule) "
                 "curve; walks over 1 km (Fig. 6.1, values not tabulated)",
}


def _tune(cfg, out: Path, params: ModelParams) -> dict:
    """Stage 1, the tuning at Table 6.1 (a cached phase, keyed by the chapter-4 descent it
    reads, by content: a rerun of ch4 invalidates it)."""
    ch4_path = Path(str(cfg["tune"].get("ch4_summary") or ""))
    tune_key = {"p": float(cfg["max_step_time_s"]), "t": cfg["tune"],
                "ch4": key_hash(json.loads(ch4_path.read_text())) if ch4_path.is_file()
                else None}
    return cached_phase(out / "phases", "tune", tune_key, lambda: tune_at_table_6_1(
        params, cfg["tune"]["max_iterations"], cfg["tune"]["ch4_summary"]))


def _sweep_variants(cfg, out: Path, variants: dict, steps_rad, triples, probs, walk: dict,
                    timings: dict):
    """Stages 2-3 for every action-set variant: its table, the VI over the triples, the walks
    and the operating points (one cached phase per variant) -> (results, action sets)."""
    cw, cl, km = walk["chain_walk"], walk["closed_loop"], walk["km"]
    results, action_sets = {}, {}
    for vi, (name, (bounds, ws)) in enumerate(variants.items()):
        acts = heuristic_actions(bounds, ws, steps_rad)
        action_sets[name] = acts
        t0 = time.perf_counter()
        table = build_table(walk["params"], Grid.strided(cfg["grid_stride"]), acts,
                            path=out / f"table_{name}.npz", chunk_size=int(cfg["chunk_size"]))
        timings[f"table_{name}_s"] = time.perf_counter() - t0

        def run_variant(table=table, acts=acts, name=name, vi=vi, bounds=bounds, ws=ws):
            return sweep_action_set(
                table, acts, triples, probs, **walk, batch_size=cfg["sweep"]["batch_size"],
                closed_loop_sweep=vi == 0, seed=int(cfg["seed"]),
                policy_path=out / f"policy_{name}.npy",
                info={"bounds": np.asarray(bounds), "heuristic_weights": ws})

        key = {"table": table.spec_hash, "triples": triples, "sigma": cfg["sigma"], "cw": cw,
               "cl": cl, "km": km, "bs": cfg["sweep"]["batch_size"], "seed": cfg["seed"]}
        t0 = time.perf_counter()
        results[name] = cached_phase(out / "phases", f"walks_{name}", key, run_variant)
        timings[f"walks_{name}_s"] = time.perf_counter() - t0
        # Memory: one table resident at a time (the 99-action one is ~1.3 GB at full size);
        # the printed table is loaded again from its file for the learning loop below.
        del table, run_variant
    return results, action_sets


def _thesis_triple(pr: dict) -> dict:
    """The thesis triple's chain (a) and closed loop (b) of the printed action set's sweep
    ``pr``, with the gap b - a (off-grid rule ``stop``) and both MFPTs."""
    a_, b_ = pr["chain"][0], pr["closed_loop_stop"]
    gap = {k: b_[k] - a_[k] for k in ("speed_mps", "sct_total_mass", "sct_thesis_3g",
                                       "falls_per_km", "energy_per_step_j", "mean_steps")}
    return {"chain_a": a_, "closed_loop_b_stop": b_,
            "closed_loop_b_nearest": pr["closed_loop_nearest"],
            "gap_b_minus_a_stop": gap,
            "chain_mfpt": pr["chain_mfpt_thesis_triple"],
            "chain_mfpt_from_start": pr["chain_mfpt_from_start"],
            "closed_loop_mfpt_censored_mle_stop": b_["mfpt_censored_mle"],
            "closed_loop_mfpt_censored_mle_nearest":
                pr["closed_loop_nearest"]["mfpt_censored_mle"]}


def main(argv=None) -> dict:
    """Run the experiment (``--tiny``: the TINY settings, for tests)."""

    cfg, out = parse_config("ch6_walking", __doc__.splitlines()[0], CONFIG, QUICK, argv,
                            tiny=TINY)
    t_start = time.perf_counter()
    label = " [quick: coarse grid]" if cfg["quick"] else ""
    params = ModelParams(max_step_time=float(cfg["max_step_time_s"]))
    grid = Grid.strided(cfg["grid_stride"])
    steps_deg = cfg["step_sizes_deg"]
    if cfg["appendix_step_sizes"]:
        steps_deg = thesis.APPENDIX_STEP_SIZES_DEG
    steps_rad = None if steps_deg is None else np.asarray(steps_deg, float) * thesis.DEG
    x0 = thesis.state_si(thesis.WALK_START_STATE)
    s0 = int(grid.bin(x0))
    probs = terrain.gaussian(float(cfg["sigma"]))
    timings = {}

    # --- 1. tuning at Table 6.1 -----------------------------------------------------------
    t0 = time.perf_counter()
    tuned = _tune(cfg, out, params)
    timings["tune_s"] = time.perf_counter() - t0

    # --- 2-3. tables, sweep, walks --------------------------------------------------------
    rng = np.random.default_rng(int(cfg["seed"]))
    triples = np.concatenate([np.asarray(cfg["weights"], float)[None],
                              rng.uniform(0, 1, (int(cfg["sweep"]["n_random"]), 3))])
    hw = np.asarray(cfg["heuristic_weights"], float)
    printed = np.asarray(thesis.TABLE_6_2_BOUNDS)
    variants = {"printed": (printed, hw), "tuned": (np.asarray(tuned["tuned_bounds"]), hw)}
    if int(cfg["fine_weights"]) > 0:
        variants["fine"] = (printed, np.linspace(0, 1, int(cfg["fine_weights"])))
    km = float(cfg["km_m"])
    cw, cl = cfg["chain_walk"], cfg["closed_loop"]
    walk = {"params": params, "x0": x0, "start_index": s0, "km": km, "chain_walk": cw,
            "closed_loop": cl}
    results, action_sets = _sweep_variants(cfg, out, variants, steps_rad, triples, probs, walk,
                                           timings)

    # --- 4. the thesis's learning loop ----------------------------------------------------
    lc = cfg["learn"]
    printed_table = build_table(params, grid, action_sets["printed"],
                                path=out / "table_printed.npz", chunk_size=int(cfg["chunk_size"]))
    t0 = time.perf_counter()
    learned = cached_phase(out / "phases", "learn",
                           {"table": printed_table.spec_hash, "lc": lc, "w": cfg["weights"],
                            "km": km, "sigma": cfg["sigma"], "seed": cfg["seed"],
                            "cw": cw, "cl": cl},
                           lambda: learn_and_walk(printed_table, action_sets["printed"], probs,
                                                  cfg["weights"], seed=int(cfg["seed"]),
                                                  learn=lc, **walk))
    timings["learn_s"] = time.perf_counter() - t0

    # --- 5. figures ------------------------------------------------------------------------
    _fig6_1(out / "fig6_1_energy_speed.png", tuned, results, triples, cfg, label)
    _learning_fig(out / "learning_loop.png", learned, km, label)
    _animation(out, cfg, params, printed_table, action_sets["printed"], x0, probs, km, label)

    thesis_triple = _thesis_triple(results["printed"])
    a_, b_ = thesis_triple["chain_a"], thesis_triple["closed_loop_b_stop"]
    summary = {
        "quick": cfg["quick"], "thesis": THESIS,
        "units": {"speed": "m/s", "sct_total_mass": "E/(M g D), M = 6 kg",
                  "sct_thesis_3g": "E/(3 g D) (the thesis's figures)", "energy": "J"},
        "grid_shape": list(grid.shape), "start_state_index": s0,
        "weights_thesis": cfg["weights"], "triples": triples,
        "tune": tuned, "variants": results, "learn": learned,
        "thesis_triple": thesis_triple,
        "n_operating_points": {k: v["operating_points"]["n"] for k, v in results.items()},
        "grid_decides": {k: v["grid_decides"] for k, v in results.items()},
        "timings_s": {**timings, "total": time.perf_counter() - t_start},
    }
    write_json(out / "summary.json", summary)
    (out / "grid_decides.md").write_text(grid_decides_table(summary["grid_decides"]))
    print(f"[ch6] thesis triple: chain (a) speed {a_['speed_mps']:.3f} m/s, SCT(6 kg) "
          f"{a_['sct_total_mass']:.3f}; closed loop (b) speed {b_['speed_mps']:.3f}, SCT "
          f"{b_['sct_total_mass']:.3f}, falls/km {b_['falls_per_km']:.3g}")
    print(f"[ch6] distinct operating points: {summary['n_operating_points']}")
    print(f"[ch6] wrote {out} in {summary['timings_s']['total']:.0f} s")
    return summary


def _fig6_1(path: Path, tuned: dict, results: dict, triples, cfg: dict, label: str) -> None:
    """Fig. 6.1: the single-step curves at Table 6.1, each action set's 1 km chain walks, the
    printed set's closed-loop sweep and its k-means centres."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5.5))
    for name, style in (("printed", "k--"), ("tuned", "C2-"), ("flat", "C7:")):
        c = tuned[f"curve_{name}"]
        ok = ~np.asarray(c["fallen"], bool)
        ax.plot(np.asarray(c["speed"])[ok], np.asarray(c["sct_thesis_3g"])[ok], style,
                marker=".", label=f"single step at Table 6.1, {name} bounds")
    markers = {"printed": "o", "tuned": "s", "fine": "^"}
    no_walks = []
    for name, res in results.items():
        sp = np.array([c["speed_mps"] for c in res["chain"]])
        sc = np.array([c["sct_thesis_3g"] for c in res["chain"]])
        ok = np.array([c["completed_fraction"] > 0 for c in res["chain"]])
        if not ok.any():  # no legend entry without markers: say so in a note instead
            no_walks.append(f"{name} actions (A={res['n_actions']})")
            continue
        ax.scatter(sp[ok], sc[ok], marker=markers[name], s=22, alpha=0.6,
                   label=f"1 km chain walks (a), {name} actions (A={res['n_actions']}), "
                         f"{res['operating_points']['n']} distinct points")
    if "closed_loop_sweep_nearest" in results["printed"]:
        cs = results["printed"]["closed_loop_sweep_nearest"]
        sp = np.array([c["speed_mps"] for c in cs])
        sc = np.array([c["sct_thesis_3g"] for c in cs])
        ok = np.isfinite(sc) & (sp > 0)
        ax.scatter(sp[ok], sc[ok], marker="x", color="C3", s=30,
                   label="closed loop on the continuous model (b), printed actions")
    for c in np.asarray(results["printed"]["kmeans3"]["centres"]).reshape(-1, 2):
        ax.plot(c[0], c[1], "*", ms=16, mfc="none", mec="C1")
    ax.plot([], [], "*", ms=12, mfc="none", mec="C1", label="k-means (k = 3) centres, printed")
    ax.set_xlabel("mean speed [m/s]")
    ax.set_ylabel("SCT = E / (3 g D)  (thesis normalisation; x 1/2 for M = 6 kg)")
    ax.set_title(f"Fig. 6.1: energy-speed results of {triples.shape[0]} weight triples, "
                 f"sigma = {cfg['sigma']} m{label}", fontsize=9)
    ax.legend(fontsize=7)
    if no_walks:
        ax.text(0.01, 0.99, "no chain walk completed 1 km: " + ", ".join(no_walks),
                transform=ax.transAxes, ha="left", va="top", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _learning_fig(path: Path, learned: dict, km: float, label: str) -> None:
    """Per-km speed and SCT of the walks finished during the on-trajectory learning."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    ks = np.arange(len(learned["km_speed"]))
    a1.plot(ks, learned["km_speed"], ".-")
    a1.set_ylabel("speed [m/s]")
    a2.plot(ks, learned["km_sct"], ".-")
    a2.set_ylabel("SCT E/(M g D), M = 6 kg")
    a2.set_xlabel(f"finished {km:g} m walks during learning")
    a1.set_title(f"On-trajectory learning: {learned['steps']} steps, {learned['falls']} falls, "
                 f"stopping rule {'met' if learned['converged'] else 'NOT met'}{label}",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _animation(out: Path, cfg: dict, params, table, acts, x0, probs, km: float,
               label: str) -> None:
    """walk.gif and state_trajectory.png: a short closed-loop walk of the printed set's
    thesis-triple policy (saved by the sweep as ``policy_printed.npy``)."""
    ac = cfg["animation"]
    pol = np.load(out / "policy_printed.npy")
    rec = run_closed_loop(jax.random.PRNGKey(ANIMATION_KEY), params, table.grid, acts, pol, x0,
                          probs, 1, heights=table.heights, target_m=km,
                          max_steps=int(ac["steps"]), record=True,
                          off_grid="nearest").records
    active = np.asarray(rec.active[0])
    n_anim = max(1, int(active.sum()))
    xs = np.asarray(rec.x[0])[:n_anim]
    hs = np.asarray(rec.height[0])[:n_anim]
    aa = np.asarray(rec.action[0])[:n_anim]
    step_acts = jax.tree_util.tree_map(lambda v: v[aa], acts)
    animate_walk(out / "walk.gif", params, xs, hs, step_acts, fps=int(ac["fps"]),
                 title=f"Closed-loop walk, weights {tuple(cfg['weights'])}, sigma "
                       f"{cfg['sigma']} m{label}")
    plot_state_trajectory(out / "state_trajectory.png", params, xs, hs, step_acts,
                          title=f"State trajectory of the animated closed-loop walk{label}")


def _pct(v) -> str:
    return "-" if v is None or not np.isfinite(v) else f"{100 * v:.1f} %"


def _num(v, fmt: str) -> str:
    """A number for the table: "-" for missing/NaN, "∞" for an infinite MFPT (no walker fell;
    written to JSON as 1e308), else ``fmt``."""
    if v is None or np.isnan(v):
        return "-"
    if abs(v) >= JSON_INF or np.isinf(v):
        return "∞" if v > 0 else "−∞"
    return format(v, fmt)


def grid_decides_table(gd: dict) -> str:
    """A small Markdown table of "where the grid decides the answer" (summary.json's
    ``grid_decides``): per action set, the thesis triple and each operating point."""
    lines = ["| set | policy | chain succ. on edge | chain X3 first | closed loop off box "
             "(stop / nearest) | worst axis side (nearest) | speed gap stop / nearest [m/s] "
             "| SCT gap stop / nearest | MFPT chain / stop / nearest (∞: no walker fell) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, g in gd.items():
        rows = [("thesis triple", g["thesis_triple"])] + [
            (f"point {p['point']} (#{p['triple_index']})", p) for p in g["operating_points"]]
        for lab, r in rows:
            e, ob, gp = r["chain_successor_edges"], r["closed_loop_off_box"], r["gap"]
            worst = "-"
            if "nearest" in ob:
                sides = [(ob["nearest"][ax][sd], f"{ax} {sd}") for ax in ("x1", "x2", "x3", "x4")
                         for sd in ("low", "high")]
                v, worst = max(sides)
                worst = f"{worst} {_pct(v)}" if v > 0 else "none"

            def two(k, gp=gp):
                return " / ".join(_num(gp[m][k], "+.3g") if m in gp else "-"
                                  for m in ("stop", "nearest"))

            mf = [next((gp[m]["chain"]["mfpt_steps"] for m in gp), None)] + [
                gp[m]["closed_loop"]["mfpt_censored_mle"] if m in gp else None
                for m in ("stop", "nearest")]
            lines.append(
                f"| {name} | {lab} | {_pct(e['any'])} | {_pct(e['x3']['low'])} | "
                f"{' / '.join(_pct(ob[m]['any']) if m in ob else '-' for m in ('stop', 'nearest'))}"
                f" | {worst} | {two('speed_mps')} | {two('sct_thesis_3g')} | "
                f"{' / '.join(_num(v, '.4g') for v in mf)} |")
    return "\n".join(lines) + "\n"


def report_rows(s: dict) -> list[dict]:
    """The reported numbers of this experiment's ``summary.json`` (rows of
    :mod:`compassgait.rows`, for ``summary.md`` and ``record.json``)."""
    th = s.get("thesis", {}) if isinstance(s.get("thesis"), dict) else {}
    rows = Rows("ch6_walking")
    row = rows.row
    tt = s.get("thesis_triple", {})
    a, b = tt.get("chain_a", {}), tt.get("closed_loop_b_stop", {})
    bn = tt.get("closed_loop_b_nearest", {})
    row("distinct operating points (6 control sets)", get_path(s, "n_operating_points.printed"),
        thesis=th.get("n_operating_points"),
        note="complete linkage, 0.05 m/s / 0.05 SCT(3g)",
        explained_in=("results_ch6", "fidelity_ch6"))
    row("distinct operating points, finer action set", get_path(s, "n_operating_points.fine"),
        thesis_text="n/a (wished for)",
        note=f"A = {fmt_value(get_path(s, 'variants.fine.n_actions'))}")

    def abn(k):
        return {"chain": a.get(k), "closed_loop_stop": b.get(k),
                "closed_loop_nearest": bn.get(k)}

    row("1 km walk completed (W = 1, 1.25, 0.0325), fraction of walkers",
        abn("completed_fraction"), thesis="yes (> 1 km)",
        explained_in=("results_ch6", "fidelity_ch6"))
    for k, lab in (("speed_mps", "mean speed [m/s]"), ("sct_thesis_3g", "SCT (3g)"),
                   ("sct_total_mass", "SCT (6 kg)"), ("falls_per_km", "falls per km"),
                   ("energy_per_step_j", "energy per step [J]")):
        row(lab + ", chain (a) / closed loop (b)", abn(k),
            thesis_text="Fig. 6.1 (not tabulated)")
    row("MFPT [steps]: chain / closed-loop Monte Carlo",
        {"chain": tt.get("chain_mfpt"),
         "closed_loop_stop": tt.get("closed_loop_mfpt_censored_mle_stop")},
        thesis=1e3, thesis_text="~1e3 steps (ch. 5)", note="censored MLE for (b)",
        explained_in=("results_ch6", "results_ch5"))
    grid_rows(row, s.get("grid_decides") or {})
    lr = s.get("learn", {})
    row("learning loop: stopping rule met, steps, falls",
        {"converged": lr.get("converged"), "steps": lr.get("steps"),
         "falls": lr.get("falls")}, thesis="yes (10 x 1 km within 5 %)",
        explained_in=("results_ch6",))
    row("tuned bounds at Table 6.1", get_path(s, "tune.tuned_bounds"),
        thesis=th.get("table_6_2_bounds"), note=str(get_path(s, "tune.tuned_source", "")),
        explained_in=("results_ch6", "results_ch34"))
    return rows.rows


def grid_rows(row, gd: dict) -> None:
    """The "where the grid decides the answer" rows, new numbers (no thesis counterpart):
    per action set, the thesis triple and every operating point."""
    if not gd:
        return
    ex = ("results_grid",)

    def sides(ob):
        return {f"{ax}_{sd}": ob[ax][sd] for ax in ("x1", "x2", "x3", "x4")
                for sd in ("low", "high")}

    tt = {k: v["thesis_triple"] for k, v in gd.items()}
    row("chain successors on a grid edge, thesis triple (per action set)",
        {k: v["chain_successor_edges"]["any"] for k, v in tt.items()},
        note="fraction of 1 km chain-walk successors on any axis's first/last value",
        explained_in=ex)
    row("chain successors on a grid edge per axis side, thesis triple (printed)",
        sides(tt["printed"]["chain_successor_edges"]) if "printed" in tt else None,
        explained_in=ex)
    row("closed-loop steps off Table 5.1's box, thesis triple (stop / nearest)",
        {k: {m: o["any"] for m, o in v["closed_loop_off_box"].items()} for k, v in tt.items()},
        note="fraction of policy lookups at a true state outside [first, last) of an axis",
        explained_in=ex)
    row("closed-loop steps off the box per axis side, thesis triple (printed, nearest)",
        sides(tt["printed"]["closed_loop_off_box"]["nearest"])
        if "printed" in tt and "nearest" in tt["printed"]["closed_loop_off_box"] else None,
        explained_in=ex)
    for k in ("speed_mps", "sct_thesis_3g", "mfpt_steps"):
        row(f"closed loop minus chain, {k}, thesis triple (stop / nearest)",
            {n: {m: g[k] for m, g in v["gap"].items()} for n, v in tt.items()},
            note="MFPT: closed-loop censored MLE minus the chain's QSD MFPT", explained_in=ex)
    for n, v in gd.items():
        pts = v.get("operating_points") or []
        if not pts:
            continue
        row(f"operating points ({n}): chain successors on a grid edge",
            [p["chain_successor_edges"]["any"] for p in pts],
            note="one per operating point (its member nearest the centre)", explained_in=ex)
        row(f"operating points ({n}): closed-loop steps off the box (stop / nearest)",
            [{m: o["any"] for m, o in p["closed_loop_off_box"].items()} for p in pts],
            explained_in=ex)
        for k in ("speed_mps", "sct_thesis_3g", "mfpt_steps"):
            row(f"operating points ({n}): closed loop minus chain, {k} (stop / nearest)",
                [{m: g[k] for m, g in p["gap"].items()} for p in pts], explained_in=ex)
        f = v.get("fastest_point")
        if f:
            row(f"fastest operating point ({n}) at X3's first value (-140 deg/s)",
                {"speed_mps": f["speed_mps"], "chain": f["chain_successors_at_x3_first"],
                 "closed_loop_lookup": f["closed_loop_at_x3_first"],
                 "closed_loop_below_box": f["closed_loop_below_x3_box"]},
                note="fractions of chain successors / closed-loop lookups", explained_in=ex)


__all__ = [
    "CONFIG", "QUICK", "THESIS", "TINY", "grid_decides_table", "grid_rows", "main",
    "report_rows",
]


if __name__ == "__main__":
    main()
