"""Chapter 4: selection pressure (Fig. 4.4-4.11), the tuned heuristic against GA points
(Fig. 4.18, 4.19), ramped vs flat profile (Fig. 4.20) and the gradient tuner (beyond the thesis).

Selection pressure uses one GA run of ``sel_generations`` generations run past convergence (as
the thesis's 80-generation sample; the convergence generation is found afterwards with the
same rule). GA points for Fig. 4.18 come from ch3_genetic's summary (``ga_summary``) when it
exists; Fig. 4.19's are a small GA sweep run here on a Table-3.2-sized box around Table 4.3.

    python experiments/ch4_heuristic.py [--quick] [--set descent_iterations=20] [--out DIR]
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from compassgait import thesis
from compassgait.control.heuristic import base_profile
from compassgait.experiment import parse_config
from compassgait.experiments.ch3_genetic import THESIS as CH3
from compassgait.io import write_json
from compassgait.model.params import ModelParams
from compassgait.optimize import ga, selection, tuner
from compassgait.rows import Rows, get_path

CONFIG = {
    "seed": 0,
    "max_step_time_s": 5.0,
    "sel_generations": 80,
    "sel_w_energy": 2.0,
    "n_walks": 5000,
    "window": 0.08,
    "descent_iterations": 50,
    "gradient_iterations": 40,
    "gradient_learning_rate": 0.05,
    "metric_normalization": "thesis_3g",
    "states": ["table_4_1", "table_4_3", "table_6_1"],
    "second_ga": {"n_ratios": 8, "n_seeds": 3, "max_generations": 100, "n_test_states": 3,
                  "n_validation": 500},
    "ga_summary": "results/ch3_genetic/summary.json",
}
QUICK = {"sel_generations": 40, "descent_iterations": 6, "gradient_iterations": 5,
         "second_ga": {"n_ratios": 3, "n_seeds": 1, "max_generations": 25, "n_test_states": 2,
                       "n_validation": 50}}
TINY = {"sel_generations": 3, "n_walks": 50, "descent_iterations": 1,
        "gradient_iterations": 1, "max_step_time_s": 1.5,
        "second_ga": {"n_ratios": 1, "n_seeds": 1, "max_generations": 2, "n_test_states": 1,
                      "n_validation": 4}}
"""Seconds-long settings on top of QUICK (``--tiny``: tests of the orchestration)."""

THESIS = {
    "normalization": "thesis_3g (E / (3 g D))",
    "ramped_vs_flat_speed_range_ratio": 4.0,
    "flat_extra_min_sct": 0.4,
    "impulse_post_convergence_window": 0.08,
    "all_walks_left_window_after_generations": 12,
    "impulse_stagnant_generations": 21,
    "kp_gains_outside_1_99_after_convergence": 2,
    "kd_gains_outside_1_99_after_convergence": 2,
    "table_6_2_bounds": [1.75, 6.27, 0.75, 2.29, 0.90, 1.35],
}

STATES = {"table_4_1": "TABLE_4_1", "table_4_3": "TABLE_4_3", "table_6_1": "TABLE_6_1"}


def _curve_dict(curve, i=0):
    return {"speeds": np.asarray(curve.speed[i]).tolist(),
            "scts": np.asarray(curve.sct[i]).tolist(),
            "scts_total_mass": np.asarray(curve.sct_total_mass[i]).tolist(),
            "fallen": np.asarray(curve.fallen[i]).tolist()}


def _names(names, flags):
    return [n for n, f in zip(names, np.asarray(flags), strict=True) if f]


def _selection(cfg, params, out_dir, plt):
    """Section 4.3's selection study: a GA run past convergence, its genome history against
    random-walk percentile bands (pre and post convergence) -> summary dict; figures."""
    import jax

    gcfg = ga.GAConfig.thesis(cfg["sel_w_energy"], max_generations=cfg["sel_generations"],
                              window=cfg["sel_generations"])  # run past convergence
    res = ga.run_ga(jax.random.PRNGKey(cfg["seed"]), params, gcfg)
    costs = np.asarray(res.best_cost)
    conv = ga.first_convergence(costs, 10, 1.0)
    hist = ga.genome_thesis_units(np.asarray(res.best_genome))
    H = np.concatenate([hist["impulse"][:, None], hist["kp"], hist["kd"]], axis=1)  # [G, 21]
    sig = np.array([0.125] + [0.125] * 10 + [0.05] * 10)
    key = jax.random.PRNGKey(cfg["seed"] + 1)
    G = H.shape[0]
    walks = selection.random_walks(key, 0.125, cfg["n_walks"], G)
    bands = np.asarray(selection.percentile_bands(walks))
    frac = np.asarray(selection.window_fraction(walks, cfg["window"]))
    c0 = conv if conv >= 0 else G - 1
    pre = selection.band_report(key, selection.drift(H[: c0 + 1], 0), sig,
                                n_walks=cfg["n_walks"], window=cfg["window"])
    post = selection.band_report(key, selection.drift(H, c0), sig, n_walks=cfg["n_walks"],
                                 window=cfg["window"])
    names = ga.GENOME_NAMES
    imp_post = np.abs(H[c0:, 0] - H[c0, 0])
    gone = np.nonzero(frac <= 0.0)[0]
    out = {
        "generations": G, "convergence_generation": conv, "w_energy": cfg["sel_w_energy"],
        "best_cost": costs.tolist(), "history_thesis_units": H.tolist(),
        "genome_names": names, "percentiles": list(selection.PERCENTILES),
        "bands_sigma_0_125": bands.tolist(), "window_fraction": frac.tolist(),
        "all_walks_left_window_at": int(gone[0]) if gone.size else -1,
        "impulse_post_convergence_max_excursion": float(imp_post.max()),
        "impulse_post_convergence_generations": int(imp_post.size - 1),
        "pre_convergence_outside_1_99": _names(names, pre.outside),
        "post_convergence_outside_1_99": _names(names, post.outside),
        "post_convergence_stagnant": _names(names, post.stagnant),
        "post_convergence_p_stagnant": dict(zip(names, np.asarray(post.p_stagnant).tolist(),
                                                strict=True)),
    }
    _selection_figures(out_dir, plt, cfg, key, H, bands, frac, conv)
    return out


def _selection_figures(out_dir, plt, cfg, key, H, bands, frac, conv) -> None:
    """Figs. 4.4-4.11: random-walk bands, the sample run's impulse and gain histories and
    their drifts against the walks (H [G, 21] in thesis units; conv: the fitness convergence
    generation, -1 for none)."""
    G = H.shape[0]
    c0 = conv if conv >= 0 else G - 1
    gens = np.arange(G)
    pct = selection.PERCENTILES

    def bands_plot(ax, sigma, n):
        b = np.asarray(selection.percentile_bands(selection.random_walks(
            key, sigma, cfg["n_walks"], max(n - 1, 1))))[:, :n]
        for p, row in zip(pct, b, strict=True):
            ax.plot(np.arange(n), row, "k:", lw=0.8)
            ax.text(n - 1, row[-1], f"{p:g}%", fontsize=6)

    fig, ax = plt.subplots(figsize=(6, 4.5))
    for p, row in zip(pct, bands, strict=True):
        ax.plot(np.arange(G + 1), row, label=f"{p:g}%")
    ax.set_xlabel("generation")
    ax.set_ylabel("random-walk value [N·s or N·m/deg]")
    ax.set_title(f"Fig. 4.4: percentiles of {cfg['n_walks']} random walks (sigma 0.125)")
    ax.legend(fontsize=6)
    ax.grid(True)
    fig.tight_layout()
    fig.savefig(out_dir / "fig4_4_random_walks.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4.5))
    ax.plot(gens, H[:, 0], "g.-")
    if conv >= 0:
        ax.axvline(conv, color="k", ls="--", label=f"fitness convergence (gen {conv})")
        ax.legend()
    ax.set_xlabel("generation")
    ax.set_ylabel("impulse [N·s]")
    ax.set_title("Fig. 4.5: impulse over a sample GA run")
    ax.grid(True)
    fig.tight_layout()
    fig.savefig(out_dir / "fig4_5_impulse_history.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4.5))
    bands_plot(ax, 0.125, G)
    ax.plot(gens, H[:, 0] - H[0, 0], "g.-", label="impulse drift")
    ax.set_xlabel("generation")
    ax.set_ylabel("drift from generation 0 [N·s]")
    ax.set_title("Fig. 4.6: impulse drift vs random-walk percentiles")
    ax.legend()
    ax.grid(True)
    fig.tight_layout()
    fig.savefig(out_dir / "fig4_6_impulse_drift.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4.5))
    ax.plot(np.arange(frac.size), 100 * frac, "b.-")
    ax.set_xlabel("generations")
    ax.set_ylabel(f"walks still within {cfg['window']} of start [%]")
    ax.set_title("Fig. 4.7: random walks (sigma 0.125) inside the window")
    ax.set_xlim(0, min(30, frac.size - 1))
    ax.grid(True)
    fig.tight_layout()
    fig.savefig(out_dir / "fig4_7_window_fraction.png", dpi=120)
    plt.close(fig)

    for name, sl, unit, fig_no, sigma in (("KP", slice(1, 11), "N·m/deg", (8, 10), 0.125),
                                          ("KD", slice(11, 21), "N·m·s/deg", (9, 11), 0.05)):
        fig, ax = plt.subplots(figsize=(6, 4.5))
        ax.plot(gens, H[:, sl])
        if conv >= 0:
            ax.axvline(conv, color="k", ls="--")
        ax.set_xlabel("generation")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.set_title(f"Fig. 4.{fig_no[0]}: {name} schedule over the sample run")
        ax.grid(True)
        fig.tight_layout()
        fig.savefig(out_dir / f"fig4_{fig_no[0]}_{name.lower()}_history.png", dpi=120)
        plt.close(fig)
        fig, ax = plt.subplots(figsize=(6, 4.5))
        n_post = G - c0
        bands_plot(ax, sigma, n_post)
        ax.plot(np.arange(n_post), H[c0:, sl] - H[c0, sl])
        ax.set_xlabel("generations after fitness convergence")
        ax.set_ylabel(f"{name} drift [{unit}]")
        ax.set_title(f"Fig. 4.{fig_no[1]}: {name} drift after convergence vs walks")
        ax.grid(True)
        fig.tight_layout()
        fig.savefig(out_dir / f"fig4_{fig_no[1]}_{name.lower()}_drift.png", dpi=120)
        plt.close(fig)


def _second_state_ga(cfg, params, tab):
    import jax
    import jax.numpy as jnp

    sg = cfg["second_ga"]
    base = ga.GAConfig.thesis(5.0, n_offspring=50, max_generations=sg["max_generations"],
                              n_test_states=sg["n_test_states"],
                              n_validation=sg["n_validation"])
    box = thesis.GA_STATE_BOX_THESIS_UNITS
    half = np.array([0.0, (box["x2_m"][1] - box["x2_m"][0]) / 2,
                     (box["x3_degps"][1] - box["x3_degps"][0]) / 2,
                     (box["x4_degps"][1] - box["x4_degps"][0]) / 2])
    centre = np.asarray(tab["state"], np.float64)
    import equinox as eqx

    g2 = eqx.tree_at(lambda c: (c.state_low, c.state_high, c.alpha_des, c.terrain), base,
                     (jnp.asarray(thesis.state_si(centre - half)),
                      jnp.asarray(thesis.state_si(centre + half)),
                      jnp.asarray(tab["alpha_des_deg"] * thesis.DEG),
                      jnp.asarray(float(tab["terrain_m"]))))
    we, ws = ga.sweep_weights(10.0, 1 / 43, sg["n_ratios"])
    res, we, ws = ga.sweep(jax.random.PRNGKey(cfg["seed"] + 7), params, g2, we, ws,
                           sg["n_seeds"])
    v = res.validation
    ok = np.asarray(v.validated)
    return {"speed": np.asarray(v.speed_mean)[ok].tolist(),
            "sct": np.asarray(v.sct_mean)[ok].tolist(),
            "sct_thesis_3g": np.asarray(v.sct_thesis_3g_mean)[ok].tolist(),
            "n_runs": int(ok.size), "n_validated": int(ok.sum())}


def _span(curve) -> tuple[float, float]:
    """(speed range [m/s], lowest SCT) of a curve's steps that did not fall."""
    ok = ~np.asarray(curve["fallen"], bool)
    s = np.asarray(curve["speeds"])[ok]
    c = np.asarray(curve["scts"])[ok]
    return (float(s.max() - s.min()) if ok.any() else 0.0,
            float(c.min()) if ok.any() else float("nan"))


def _figures(out_dir: Path, cfg: dict, plt, summary: dict, tuned: dict, d41: dict,
             gradient_history, ga_pts, second) -> None:
    """Figs. 4.18-4.20 and the tuners' cost comparison."""
    norm = cfg["metric_normalization"]
    ylab = "SCT = E/(3 g D) (thesis normalisation)" if norm == "thesis_3g" else \
        "SCT = E/(M g D), M = 6 kg"

    def curve_plot(fname, title, series, pts=None, pts_key="sct", extra=None):
        fig, ax = plt.subplots(figsize=(6, 4.5))
        if pts is not None and len(pts["speed"]):
            ax.plot(pts["speed"], pts[pts_key], "b.", alpha=0.6, label="GA points")
        for label, cur, style in series:
            ok = ~np.asarray(cur["fallen"], bool)
            s, c = np.asarray(cur["speeds"]), np.asarray(cur["scts"])
            ax.plot(s[ok], c[ok], style, label=label)
        if extra is not None:  # the thesis's reference for this figure
            extra(ax)
        ax.set_xlabel("step speed [m/s]")
        ax.set_ylabel(ylab)
        ax.set_title(title + (" [quick]" if cfg["quick"] else ""))
        ax.legend(fontsize=8)
        ax.grid(True)
        fig.tight_layout()
        fig.savefig(out_dir / fname, dpi=120)
        plt.close(fig)

    def thesis_frontier(ax):
        # the thesis's GA frontier (its Fig. 3.3 fit, E/(3 g D)), which Fig. 4.18's tuned curve
        # "closely approximates"; halved for the M = 6 kg normalisation

        c = np.asarray(CH3["fig3_3_fit_coefficients"]) * (1.0 if norm == "thesis_3g" else 0.5)
        sx = np.linspace(0.33, 1.25, 50)
        ax.plot(sx, np.polyval(c, sx), "k--", lw=1.5, label="thesis: GA frontier (Fig. 3.3 fit)")

    def thesis_ratio(ax):
        ax.text(0.02, 0.97, f"thesis: ramped speed range about "
                f"{THESIS['ramped_vs_flat_speed_range_ratio']:g}x the flat one's, flat lowest "
                f"SCT +{THESIS['flat_extra_min_sct']:g} (3 g)", transform=ax.transAxes,
                va="top", fontsize=7, bbox={"facecolor": "white", "alpha": 0.8})

    curve_plot("fig4_18_tuned_vs_ga.png", "Fig. 4.18: tuned heuristic vs GA (Table 4.1)",
               [("tuned heuristic (descent)", d41["curve"], "r.-"),
                ("tuned heuristic (gradient)", summary["gradient_tuner"]["curve"], "m.--")],
               ga_pts, extra=thesis_frontier)
    if second is not None:
        key = "sct_thesis_3g" if norm == "thesis_3g" else "sct"
        curve_plot("fig4_19_second_state.png", "Fig. 4.19: tuned heuristic vs GA (Table 4.3)",
                   [("tuned heuristic", tuned["table_4_3"]["curve"], "r.-")], second, key)
    curve_plot("fig4_20_ramped_vs_flat.png", "Fig. 4.20: ramped vs flat profile (Table 4.1)",
               [("ramped", d41["curve"], "r.-"), ("flat", summary["flat_curve"], "k.-")],
               extra=thesis_ratio)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    ax.plot(np.arange(len(d41["history_metric"])) * 640, d41["history_metric"], "r.-",
            label="64-probe descent")
    ax.plot(np.arange(len(gradient_history)) * 10, gradient_history, "m.-",
            label="gradient (Adam, forward-mode)")
    ax.set_xlabel("steps simulated")
    ax.set_ylabel("tradeoff metric P (Eq. 4.4)")
    ax.set_title("Tuner cost: metric vs steps (Table 4.1)" + (" [quick]" if cfg["quick"] else ""))
    ax.legend()
    ax.grid(True)
    fig.tight_layout()
    fig.savefig(out_dir / "tuner_comparison.png", dpi=120)
    plt.close(fig)


def _descents(cfg, params, norm: str, progress) -> dict:
    """The Section 4.4 descent at every state of ``cfg["states"]`` -> {state: bounds, metric,
    iterations, history and single-step curve}."""
    tuned = {}
    for name in progress(cfg["states"], desc="descent per state"):
        tab = getattr(thesis, STATES[name])
        x = thesis.state_si(tab["state"])
        alpha = tab["alpha_des_deg"] * thesis.DEG
        res = tuner.descend(params, x, alpha, tab["terrain_m"],
                            max_iterations=cfg["descent_iterations"], normalization=norm)
        c, m = tuner.evaluate_bounds(params, res.bounds[None], x, alpha, tab["terrain_m"],
                                     normalization=norm)
        tuned[name] = {"bounds": res.bounds.tolist(), "metric": float(m.value[0]),
                       "iterations": res.iterations, "converged_on_revisit": res.converged,
                       "steps": res.steps, "wall_s": res.wall_s,
                       "history_metric": res.history_metric.tolist(),
                       "curve": _curve_dict(c)}
    return tuned


def _flat_descent(cfg, params, norm: str) -> dict:
    """The flat-profile descent at Table 4.1 (Fig. 4.20) and its single-step curve."""
    tab = thesis.TABLE_4_1
    x = thesis.state_si(tab["state"])
    alpha = tab["alpha_des_deg"] * thesis.DEG
    kp_f, kd_f = base_profile("flat")
    fres = tuner.descend(params, x, alpha, tab["terrain_m"], kp_base=kp_f, kd_base=kd_f,
                         max_iterations=cfg["descent_iterations"], normalization=norm)
    fc, fm = tuner.evaluate_bounds(params, fres.bounds[None], x, alpha, tab["terrain_m"],
                                   kp_base=kp_f, kd_base=kd_f, normalization=norm)
    return {**_curve_dict(fc), "bounds": fres.bounds.tolist(), "metric": float(fm.value[0]),
            "iterations": fres.iterations, "steps": fres.steps}


def _gradient(cfg, params, norm: str, d41: dict):
    """The gradient tuner at Table 4.1 against the descent there (``d41``) -> (summary entry,
    metric history)."""
    tab = thesis.TABLE_4_1
    x = thesis.state_si(tab["state"])
    alpha = tab["alpha_des_deg"] * thesis.DEG
    gres = tuner.gradient_tune(params, x, alpha, tab["terrain_m"],
                               iterations=cfg["gradient_iterations"],
                               learning_rate=cfg["gradient_learning_rate"], normalization=norm)
    gc, gm = tuner.evaluate_bounds(params, gres.bounds[None], x, alpha, tab["terrain_m"],
                                   normalization=norm)
    return {
        "bounds": gres.bounds.tolist(), "metric": float(gm.value[0]),
        "history_metric": gres.history_metric.tolist(),
        "history_smoothed": gres.history_smoothed.tolist(), "iterations": gres.iterations,
        "steps": gres.steps, "tangents_per_step": 6, "wall_s": gres.wall_s,
        "curve": _curve_dict(gc),
        "descent_metric": d41["metric"], "descent_steps": d41["steps"],
        "descent_wall_s": d41["wall_s"],
        "winner": "gradient" if float(gm.value[0]) < d41["metric"] else "descent",
    }, gres.history_metric


def main(argv=None) -> int:

    cfg, out_dir = parse_config("ch4_heuristic", __doc__.splitlines()[0], CONFIG, QUICK, argv,
                                tiny=TINY)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from tqdm import tqdm

    params = ModelParams(max_step_time=cfg["max_step_time_s"])
    norm = cfg["metric_normalization"]
    t_all = time.perf_counter()
    summary = {"thesis": THESIS, "metric_normalization": norm,
               "units": {"speed": "m/s", "sct": f"metric normalisation ({norm})",
                         "scts_total_mass": "E/(M g D), M = 6 kg"}}
    summary["selection_pressure"] = _selection(cfg, params, out_dir, plt)

    tuned = _descents(cfg, params, norm, tqdm)
    first = cfg["states"][0]
    summary["tuned_bounds"] = tuned[first]["bounds"]
    summary["tuned_state"] = first
    summary["tuned_curve"] = tuned[first]["curve"]
    summary["tuned_metric"] = tuned[first]["metric"]
    summary["descent"] = tuned
    summary["flat_curve"] = _flat_descent(cfg, params, norm)

    r_rng, r_min = _span(tuned.get("table_4_1", tuned[first])["curve"])
    f_rng, f_min = _span(summary["flat_curve"])
    summary["ramped_vs_flat"] = {
        "ramped_speed_range": r_rng, "flat_speed_range": f_rng,
        "speed_range_ratio": r_rng / f_rng if f_rng > 0 else None,
        "ramped_min_sct": r_min, "flat_min_sct": f_min, "flat_minus_ramped_min_sct":
            f_min - r_min, "thesis_speed_range_ratio": 4.0, "thesis_flat_extra_min_sct": 0.4}

    d41 = tuned.get("table_4_1", tuned[first])
    summary["gradient_tuner"], gradient_history = _gradient(cfg, params, norm, d41)

    # GA points: Table 3.2 box from ch3, second state from a sweep here
    ga_pts = None
    p = Path(cfg["ga_summary"])
    if p.exists():
        pts = [q for q in json.loads(p.read_text())["points"] if q["validated"]]
        key = "sct_thesis_3g" if norm == "thesis_3g" else "sct"
        ga_pts = {"speed": [q["speed"] for q in pts], "sct": [q[key] for q in pts],
                  "source": str(p)}
    summary["ga_points_table_3_2"] = ga_pts
    second = None
    if "table_4_3" in tuned:
        second = _second_state_ga(cfg, params, thesis.TABLE_4_3)
        summary["ga_points_table_4_3"] = second

    _figures(out_dir, cfg, plt, summary, tuned, d41, gradient_history, ga_pts, second)

    summary["wall_s"] = time.perf_counter() - t_all
    write_json(out_dir / "summary.json", summary)
    print(f"tuned bounds ({first}): {np.round(summary['tuned_bounds'], 4)} P="
          f"{summary['tuned_metric']:.4f}; gradient P={summary['gradient_tuner']['metric']:.4f}"
          f"; ramped/flat speed range {summary['ramped_vs_flat']['speed_range_ratio']}; "
          f"wall {summary['wall_s']:.1f} s -> {out_dir}")
    return 0


def report_rows(s: dict) -> list[dict]:
    """The reported numbers of this experiment's ``summary.json`` (rows of
    :mod:`compassgait.rows`, for ``summary.md`` and ``record.json``)."""
    th = s.get("thesis", {}) if isinstance(s.get("thesis"), dict) else {}
    rows = Rows("ch4_heuristic")
    row = rows.row
    row("ramped/flat speed-range ratio", get_path(s, "ramped_vs_flat.speed_range_ratio"),
        thesis=th.get("ramped_vs_flat_speed_range_ratio"), note="Fig. 4.20",
        explained_in=("results_ch34", "fidelity_ch34"))
    row("flat minus ramped min SCT", get_path(s, "ramped_vs_flat.flat_minus_ramped_min_sct"),
        thesis=th.get("flat_extra_min_sct"), note="3g",
        explained_in=("results_ch34", "fidelity_ch34"))
    row("Table 6.2 bounds (descent at Table 6.1)", get_path(s, "descent.table_6_1.bounds"),
        thesis=th.get("table_6_2_bounds"), note="64-probe descent",
        explained_in=("results_ch34", "fidelity_ch34"))
    for k, ours in (("impulse_post_convergence_window",
                     "impulse_post_convergence_max_excursion"),
                    ("all_walks_left_window_after_generations",
                     "all_walks_left_window_at")):
        row(k.replace("_", " "), get_path(s, f"selection_pressure.{ours}"), thesis=th.get(k),
            note="selection pressure", explained_in=("results_ch34",))
    return rows.rows


__all__ = [
    "CONFIG", "QUICK", "STATES", "THESIS", "TINY", "main", "report_rows",
]


if __name__ == "__main__":
    sys.exit(main())
