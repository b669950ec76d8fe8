"""Claims audit (issue 12): each headline thesis number we do not reproduce, measured under
text vs appendix mechanics and text vs appendix settings.

Rows (claims) and what measures them:

- ``ramped_vs_flat_speed_range`` (Fig. 4.20, thesis ~4x) and ``flat_minus_ramped_min_sct``
  (+0.4): the 64-probe descent from Table 4.1 with the ramped and the flat gain profile
  (ch4_heuristic's measurement).
- ``tuned_minus_ga_lowest_sct`` (Fig. 4.18, "closely matches": ~0): the tuned ramped curve's
  lowest SCT minus the lowest validated SCT of a GA sweep on the Table 3.2 box.
- ``fig3_3_quadratic`` (0.9247 S^2 - 0.1634 S + 0.2335): quadratic fit of that sweep's
  validated (speed, SCT) points (ch3_genetic's measurement).
- ``table_6_2_bounds`` ((1.75, 6.27, 0.75, 2.29, 0.90, 1.35)): the descent at Table 6.1.
- ``mfpt_sigma_0_01`` (~1e3 steps): robustness VI + MFPT on a strided Table 5.1 table at
  sigma = 0.01 m (ch5_robustness's measurement).
- :data:`GA_SECONDARY`: chapter 3's other numbers, read off the same GA sweeps (the Fig. 3.3
  fit's R², its slowest and fastest points, the Fig. 4.1 impulse-speed R²).

Columns: ``text`` (text mechanics, text settings: today), ``mechanics`` (appendix mechanics,
text settings), ``settings`` (text mechanics, appendix settings), ``both``; plus each appendix
switch alone where ``one_at_a_time`` says so. SCT is E / (3 g D) throughout (the thesis's and
today's normalisation), so the 3 g normalisation is not a factor in any row.

"Appendix mechanics" differs by claim, because the appendix ran three step functions. The
table (MFPT) uses ``AppendixMechanics.full()``, the appendix's ``StepToStepTFarchive``. The
tuner's metric (``GetHeuristicFitness.m``) and the GA (``genopt3m1.m``) ran ``StepToStepGOA``
with the GA section's ``BipedOneStepEOM``: ``AppendixMechanics.full(TUNER_VARIANT)`` and
``AppendixMechanics.full(GA_VARIANT)`` (both ``"goa_ga"``; the reading is explained at
:data:`TUNER_VARIANT`, and the tuner rows also record the walking-section copy as
``walking_goa_text_settings``). Each tuner/GA row also records
``dynamics_only_text_settings``: the nine impact/swing switches of :data:`DYNAMICS` with the
text outputs (the previous audit's "mechanics" column); the one-at-a-time entries add the
variant alone (GOA outputs on the text dynamics).
Appendix settings: tuner ``DescentSettings.appendix()`` (deltas 0.1/0.05, start
(2.93, 5.6, 0.65, 2.3, 0.66, 1.4), fixed iterations), GA ``GAConfig.appendix()`` (penalty 150,
sum w = 11, one test state, initial impulse 1 N·s), terrain ``monte_carlo_probs`` (10^6
samples, rounded to 1e-4).

Figures: ``claims_figures.png`` (Fig. 3.3, 4.18, 4.20 under text and appendix mechanics side by
side, the thesis's fit dashed and labelled "thesis") and ``table6_2_bounds.png``.

Verdict per row: the column whose gap to the thesis (:func:`gap`) is smallest, if it closes at
least half of the text column's gap; otherwise ``unexplained``. Rows measured one switch at a
time also get a ``switch_verdict`` (:func:`switch_verdict`): the best switch alone, if it closes
half of the gap by itself.

    python experiments/claims.py [--quick] [--tiny] [--set tuner.iterations=10] [--out DIR]
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from compassgait import terrain, thesis
from compassgait.analysis.fits import linear_fit, quadratic_fit
from compassgait.cache import cached_phase
from compassgait.control.heuristic import base_profile, robustness_actions
from compassgait.experiment import parse_config, release_compiled
from compassgait.io import from_jsonable, write_json
from compassgait.mdp import Grid, build_table
from compassgait.mdp.costs import robustness_cost
from compassgait.mdp.mfpt import mfpt
from compassgait.mdp.value_iteration import value_iteration
from compassgait.model.appendix import AppendixMechanics, monte_carlo_probs, switch_names
from compassgait.model.params import ModelParams
from compassgait.optimize import ga, tuner
from compassgait.terrain import thesis_heights

CONFIG = {
    "seed": 0,
    "tuner": {"iterations": 50},
    "ga": {"n_ratios": 11, "n_seeds": 5, "max_generations": 100, "n_offspring": 50,
           "n_test_states": 3, "n_validation": 500},
    "mfpt": {"grid_stride": 1, "sigma": 0.01, "mc_samples": 1_000_000, "chunk_size": 2048,
             "dynamics_only": True},
    "one_at_a_time": {"tuner": True, "ga": True, "mfpt": True},
    "dynamics_column": True,
}
QUICK = {"tuner": {"iterations": 15},
         "ga": {"n_ratios": 5, "n_seeds": 1, "max_generations": 30, "n_test_states": 2,
                "n_validation": 100},
         "mfpt": {"grid_stride": 3},
         "one_at_a_time": {"tuner": True, "ga": False, "mfpt": False}}
TINY = {"tuner": {"iterations": 1},
        "ga": {"n_ratios": 5, "n_seeds": 1, "max_generations": 3, "n_offspring": 8,
               "n_test_states": 1, "n_validation": 4},
        "mfpt": {"grid_stride": 6, "mc_samples": 10_000, "chunk_size": 512,
                 "dynamics_only": False},
        "one_at_a_time": {"tuner": False, "ga": False, "mfpt": False},
        "dynamics_column": False}
"""Seconds-long settings on top of QUICK (``--tiny``: tests of the orchestration)."""

RULES = {"seed": {"lo": 0, "integer": True}, "tuner.iterations": {"lo": 1, "integer": True},
         "ga.n_ratios": {"lo": 1, "integer": True}, "ga.n_seeds": {"lo": 1, "integer": True},
         "ga.max_generations": {"lo": 1, "integer": True},
         "ga.n_offspring": {"lo": 1, "integer": True},
         "ga.n_test_states": {"lo": 1, "integer": True},
         "ga.n_validation": {"lo": 1, "integer": True},
         "mfpt.grid_stride": {"lo": 1, "integer": True},
         "mfpt.sigma": {"lo": 0.0, "lo_open": True},
         "mfpt.mc_samples": {"lo": 1, "integer": True},
         "mfpt.chunk_size": {"lo": 1, "integer": True}}

THESIS = {
    "ramped_vs_flat_speed_range": 4.0,
    "flat_minus_ramped_min_sct": 0.4,
    "tuned_minus_ga_lowest_sct": 0.0,
    "fig3_3_quadratic": [0.9247, -0.1634, 0.2335],
    "table_6_2_bounds": [1.75, 6.27, 0.75, 2.29, 0.90, 1.35],
    "mfpt_sigma_0_01": 1e3,
    # numbers of chapter 3 (docs/results.md) from the same GA sweeps
    "fig3_3_r2": 0.9924,
    "ga_slowest_point": [0.33, 0.3],
    "ga_fastest_point": [1.25, 1.5],
    "impulse_speed_r2": 0.9736,
}
GA_SECONDARY = ("fig3_3_r2", "ga_slowest_point", "ga_fastest_point", "impulse_speed_r2")
"""Chapter-3 numbers with a thesis counterpart, read off each column's GA sweep (no extra runs):
the Fig. 3.3 fit's R², the slowest and fastest validated (speed [m/s], SCT) points (the
thesis's Fig. 3.3 spans 0.33 .. 1.25 m/s at SCT 0.3 .. 1.5) and the Fig. 4.1 impulse-speed
line's R²."""
DYNAMICS = ("push_off_frame", "swap_rate", "impact_inertia", "impact_units",
            "octave_kinematics", "time_limit", "hip_check_off", "recross_falls",
            "outcome_checks_off")
"""The appendix switches that act in the impact and the swing (shared by the appendix's table,
walking and GA steps); used as "appendix mechanics" for the tuner and GA claims."""
TUNER_VARIANT = "goa_ga"
"""The appendix step of the tuner's metric: ``GetHeuristicFitness.m`` calls ``StepToStepGOA.m``,
and the Gradient-Descent section's file list points to the GA section's ``BipedOneStepEOM.m``
("See page 195"; it does not say which ``StepToStepGOA.m`` copy). The reference data's
``cases_c`` runs it with the GA-section files (``ga_section``), so the "appendix mechanics"
column of the tuner rows is ``AppendixMechanics.full(TUNER_VARIANT)``; the walking-section
copy (:data:`TUNER_ALT_VARIANT`) is recorded beside it."""
TUNER_ALT_VARIANT = "goa"
"""The walking-section ``StepToStepGOA.m`` (0.75 s window, ``final_index - 1``): the other
reading of which step the tuner ran; its text-settings value is in each tuner row."""
GA_VARIANT = "goa_ga"
"""The appendix step of the GA (``genopt3m1.m`` calls the GA-section copy of
``StepToStepGOA.m``): the "appendix mechanics" column of the GA rows."""
COLUMNS = ("text", "mechanics", "settings", "both")
EXPLAINED_FRACTION = 0.5
"""A column explains a row if it closes at least this fraction of the text column's gap."""


def dynamics_mechanics():

    return AppendixMechanics(**{n: True for n in DYNAMICS})


def gap(claim: str, value) -> float:
    """Distance of a measured value from the thesis's: |log(v / thesis)| for the ratio and the
    MFPT (orders of magnitude matter), max |v - thesis| over entries for the vectors (the fit
    as its values at S = 0.33, 0.8, 1.25 m/s, the thesis's speed range), |v - thesis| else."""
    t = THESIS[claim]
    v = np.asarray(value, np.float64)
    if not np.all(np.isfinite(v)) and claim != "mfpt_sigma_0_01":
        return float("inf")  # not measurable (e.g. too few GA points for a fit)
    if claim in ("ramped_vs_flat_speed_range", "mfpt_sigma_0_01"):
        if not np.isfinite(v) or v <= 0:  # an infinite MFPT is a measurement, but no match
            return float("inf")
        return float(abs(np.log10(v / t)))
    if claim == "fig3_3_quadratic":
        s = np.array([0.33, 0.8, 1.25])
        return float(np.max(np.abs(np.polyval(v, s) - np.polyval(t, s))))
    return float(np.max(np.abs(v - np.asarray(t))))


def verdict(claim: str, values: dict) -> dict:
    """Which column (mechanics / settings / both) brings the row closest to the thesis, and how
    much of the text column's gap it closes; ``unexplained`` if none closes half."""
    g = {k: gap(claim, values[k]) for k in COLUMNS if k in values}
    g0 = g["text"]
    best = min((k for k in g if k != "text"), key=lambda k: g[k])
    closed = (g0 - g[best]) / g0 if np.isfinite(g0) and g0 > 0 else (
        1.0 if np.isfinite(g[best]) and not np.isfinite(g0) else 0.0)
    label = {"mechanics": "mechanics", "settings": "settings",
             "both": "mechanics+settings"}[best] if closed >= EXPLAINED_FRACTION else \
        "unexplained"
    return {"verdict": label, "closest_column": best, "gap": g,
            "fraction_of_gap_closed": float(closed)}


def switch_verdict(row: dict) -> dict:
    """The best single switch of a row (its ``one_at_a_time`` values, text settings otherwise):
    ``best_single_switch`` {switch, value, gap, fraction_of_gap_closed} and
    ``switch_verdict``: ``"<switch> alone"`` if it closes at least
    :data:`EXPLAINED_FRACTION` of the text column's gap, else ``"no single switch"``. A row
    can be unexplained by the columns (every defect together) and still be explained by one
    defect alone, when the others move it away again. Empty for a row without switches.
    Works on a row read back from ``summary.json`` too (values through
    :func:`compassgait.io.from_jsonable`)."""
    alone = row.get("one_at_a_time") or {}
    if not alone:
        return {}
    claim = row["claim"]
    g0 = gap(claim, from_jsonable(row["text"]))
    g_alone = {k: gap(claim, from_jsonable(v)) for k, v in alone.items()}
    best = min(g_alone, key=g_alone.get)
    closed = (g0 - g_alone[best]) / g0 if np.isfinite(g0) and g0 > 0 else 0.0
    return {"best_single_switch": {"switch": best, "value": alone[best], "gap": g_alone[best],
                                   "fraction_of_gap_closed": float(closed)},
            "switch_verdict": (f"{best} alone" if closed >= EXPLAINED_FRACTION
                               else "no single switch")}


# ---------------------------------------------------------------------------------------------
# Measurements (each reuses the library functions the chapter experiments call)


def _span(curve):
    ok = ~np.asarray(curve.fallen[0], bool)
    s, c = np.asarray(curve.speed[0])[ok], np.asarray(curve.sct[0])[ok]
    if not ok.any():
        return 0.0, float("nan")
    return float(s.max() - s.min()), float(c.min())


def tuner_claims(params, settings) -> dict:
    """Ramped/flat descent at Table 4.1 and the ramped descent at Table 6.1 (ch4_heuristic's
    measurement; the probes go through the lane pool, ``descend(pooled=True)``)."""

    out = {}
    kw = settings.kwargs()
    for state, name in (("TABLE_4_1", "t41"), ("TABLE_6_1", "t61")):
        tab = getattr(thesis, state)
        x = thesis.state_si(tab["state"])
        alpha = tab["alpha_des_deg"] * thesis.DEG
        profiles = {"ramped": base_profile("ramped")}
        if name == "t41":
            profiles["flat"] = base_profile("flat")
        for prof, (kp, kd) in profiles.items():
            res = tuner.descend(params, x, alpha, tab["terrain_m"], kp_base=kp, kd_base=kd,
                                pooled=True, **kw)
            c, m = tuner.evaluate_bounds(params, res.bounds[None], x, alpha, tab["terrain_m"],
                                         kp_base=kp, kd_base=kd, pooled=True)
            out[f"{name}_{prof}"] = {"bounds": res.bounds.tolist(),
                                     "metric": float(m.value[0]),
                                     "iterations": res.iterations, "span": _span(c),
                                     "curve": {"speed": np.asarray(c.speed[0]).tolist(),
                                               "sct": np.asarray(c.sct[0]).tolist(),
                                               "fallen": np.asarray(c.fallen[0]).tolist()}}
    r_rng, r_min = out["t41_ramped"]["span"]
    f_rng, f_min = out["t41_flat"]["span"]
    out["ramped_vs_flat_speed_range"] = r_rng / f_rng if f_rng > 0 else float("inf")
    out["flat_minus_ramped_min_sct"] = f_min - r_min
    out["tuned_lowest_sct"] = r_min
    out["table_6_2_bounds"] = out["t61_ramped"]["bounds"]
    # a curve with no non-falling point has no speed range or minimum SCT: say so
    why = {}
    for prof in ("ramped", "flat"):
        if not np.isfinite(out[f"t41_{prof}"]["span"][1]):
            msg = f"the tuned {prof} curve at Table 4.1 falls at every weight"
            for k in ("ramped_vs_flat_speed_range", "flat_minus_ramped_min_sct") + (
                    ("tuned_lowest_sct",) if prof == "ramped" else ()):
                why[k] = "; ".join(filter(None, (why.get(k), msg)))
    out["not_measurable"] = why
    return out


def ga_claims(key, params, gcfg_fn, cfg) -> dict:
    """A GA sweep on the Table 3.2 box (ch3_genetic's ``run_many``): lowest validated SCT and
    the Fig. 3.3 quadratic fit of the validated points (falls back to the points with at least
    one non-failing validation step if fewer than 3 validated, flagged)."""
    import jax

    g = cfg["ga"]
    gcfg = gcfg_fn(n_offspring=g["n_offspring"], max_generations=g["max_generations"],
                   n_test_states=g["n_test_states"], n_validation=g["n_validation"])
    weight_sum = float(gcfg.w_energy + gcfg.w_speed)
    we, ws = ga.sweep_weights(10.0, 1.0 / 43.0, g["n_ratios"], weight_sum=weight_sum)
    we, ws = np.tile(we, g["n_seeds"]), np.tile(ws, g["n_seeds"])
    keys = jax.random.split(key, we.size)
    res = ga.run_many(keys, params, we, ws, gcfg)
    v = res.validation
    val = np.asarray(v.validated, bool)
    speed, sct3 = np.asarray(v.speed_mean), np.asarray(v.sct_thesis_3g_mean)
    use, relaxed = val, False
    if use.sum() < 3:
        use, relaxed = np.asarray(v.n_failed) < g["n_validation"], True
    fit = quadratic_fit(speed[use], sct3[use]) if use.sum() >= 3 else {
        "coefficients": [float("nan")] * 3, "r2": float("nan")}
    impulse = np.asarray(res.genome)[:, ga.IMPULSE_INDEX][use]
    why = {} if use.sum() >= 3 else {
        "fig3_3_quadratic": f"{int(use.sum())} GA points with a non-failing validation step "
                            "(a quadratic needs 3)"}
    if not use.any():
        why["ga_lowest_sct"] = "no GA run has a non-failing validation step"
    return {"n_runs": int(val.size), "n_validated": int(val.sum()), "fit_relaxed": relaxed,
            "not_measurable": why,
            "speed": speed[use].tolist(), "sct_thesis_3g": sct3[use].tolist(),
            "impulse_ns": impulse.tolist(),
            "ga_lowest_sct": float(sct3[use].min()) if use.any() else float("nan"),
            "fig3_3_quadratic": [float(c) for c in fit["coefficients"]],
            "fig3_3_r2": float(fit["r2"])}


def ga_secondary(g: dict) -> dict:
    """The :data:`GA_SECONDARY` values of one GA sweep's record ``g`` (from :func:`ga_claims`),
    with a ``not_measurable`` reason where a value cannot be formed."""

    s, c = np.asarray(g["speed"], float), np.asarray(g["sct_thesis_3g"], float)
    out, why = {}, {}
    if s.size >= 3:
        out["fig3_3_r2"] = float(quadratic_fit(s, c)["r2"])
    else:
        out["fig3_3_r2"] = float("nan")
        why["fig3_3_r2"] = f"{s.size} GA points (a quadratic needs 3)"
    for name, i in (("ga_slowest_point", np.argmin(s) if s.size else None),
                    ("ga_fastest_point", np.argmax(s) if s.size else None)):
        out[name] = [float(s[i]), float(c[i])] if i is not None else [float("nan")] * 2
        if i is None:
            why[name] = "no GA point"
    imp = np.asarray(g.get("impulse_ns", []), float)
    if imp.size >= 3 and imp.size == s.size:
        out["impulse_speed_r2"] = float(linear_fit(s, imp)["r2"])
    else:
        out["impulse_speed_r2"] = float("nan")
        why["impulse_speed_r2"] = ("the impulses were not recorded" if "impulse_ns" not in g
                                   else f"{imp.size} GA points (a line needs 3)")
    out["not_measurable"] = why
    return out


def build(params, cfg):

    m = cfg["mfpt"]
    return build_table(params, Grid.strided(m["grid_stride"]), robustness_actions(),
                       progress=False, chunk_size=m["chunk_size"])


def mfpt_claim(table, probs) -> float:
    """Robustness VI (gamma 0.9) then the MFPT of its policy (ch5_robustness)."""

    r = value_iteration(table, probs, robustness_cost(table), gamma=thesis.GAMMA, tol=1e-10)
    return float(mfpt(table, probs, r.policy).mfpt)


FIGURE_COLUMNS = (("text", "text mechanics, text settings"),
                  ("mechanics", "appendix mechanics (GOA step), text settings"),
                  ("both", "appendix mechanics and settings"))
"""The columns drawn side by side in ``claims_figures.png``."""


def plot_figures(summary: dict, out_dir) -> list:
    """Fig. 3.3, 4.18 and 4.20 under text and appendix mechanics side by side, with the
    thesis's curves in a distinct style labelled "thesis" (``claims_figures.png``), and the
    Table 6.1 descent's bounds beside Table 6.2 (``table6_2_bounds.png``). Returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    thesis_fit = np.asarray(THESIS["fig3_3_quadratic"])
    xs = np.linspace(0.3, 1.3, 60)
    tag = " [quick]" if summary["quick"] else ""
    fig, axes = plt.subplots(3, len(FIGURE_COLUMNS), figsize=(5.2 * len(FIGURE_COLUMNS), 12),
                             squeeze=False)
    for j, (col, title) in enumerate(FIGURE_COLUMNS):
        g, t = summary["ga"][col], summary["tuner"][col]
        # Fig. 3.3: GA points and their quadratic
        ax = axes[0, j]
        ax.plot(g["speed"], g["sct_thesis_3g"], "b.", label="GA points (validated)")
        if np.all(np.isfinite(g["fig3_3_quadratic"])) and len(g["speed"]):
            lo, hi = min(g["speed"]), max(g["speed"])
            sx = np.linspace(lo, hi, 50)
            ax.plot(sx, np.polyval(g["fig3_3_quadratic"], sx), "b-", label="quadratic fit")
        ax.plot(xs, np.polyval(thesis_fit, xs), "k--", lw=2, label="thesis (Fig. 3.3 fit)")
        ax.set_title(f"Fig. 3.3 -- {title}{tag}", fontsize=9)
        # Fig. 4.18: tuned ramped curve at Table 4.1 vs the GA points
        ax = axes[1, j]
        ax.plot(g["speed"], g["sct_thesis_3g"], "b.", alpha=0.5, label="GA points")
        c = t["t41_ramped"]["curve"]
        ok = ~np.asarray(c["fallen"], bool)
        ax.plot(np.asarray(c["speed"])[ok], np.asarray(c["sct"])[ok], "r.-",
                label="tuned heuristic (ramped)")
        ax.plot(xs, np.polyval(thesis_fit, xs), "k--", lw=2,
                label="thesis (GA frontier it 'closely matches')")
        ax.set_title(f"Fig. 4.18 -- {title}{tag}", fontsize=9)
        # Fig. 4.20: ramped vs flat profile at Table 4.1
        ax = axes[2, j]
        for prof, style in (("ramped", "r.-"), ("flat", "k.-")):
            c = t[f"t41_{prof}"]["curve"]
            ok = ~np.asarray(c["fallen"], bool)
            ax.plot(np.asarray(c["speed"])[ok], np.asarray(c["sct"])[ok], style, label=prof)
        # a summary read back from JSON has None for nan and +-JSON_INF for +-inf
        ratio, dsct = (float(from_jsonable(t[k]))
                       for k in ("ramped_vs_flat_speed_range", "flat_minus_ramped_min_sct"))
        why = t.get("not_measurable", {}).get("ramped_vs_flat_speed_range")
        # no raw 'inf'/'nan' on a figure: say what the value means instead
        r_txt = (f"{ratio:.3g}x" if np.isfinite(ratio) else
                 "not finite (the flat curve has at most one point)")
        d_txt = (f"{dsct:+.2f}" if np.isfinite(dsct) else "not measurable (no flat curve)")
        ax.text(0.02, 0.97, f"speed range ramped/flat = {r_txt}\nthesis: about 4x; flat "
                f"min SCT +{THESIS['flat_minus_ramped_min_sct']}\nhere: {d_txt}"
                + (f"\n({why})" if why else ""), transform=ax.transAxes, va="top",
                fontsize=8, bbox={"facecolor": "white", "alpha": 0.8})
        ax.set_title(f"Fig. 4.20 -- {title}{tag}", fontsize=9)
    for ax in axes.ravel():
        data = [ln for ln in ax.get_lines()
                if not str(ln.get_label()).startswith("thesis") and len(ln.get_xdata())]
        if not data:  # an empty panel says why
            ax.text(0.5, 0.5, "no non-failing point in this column", transform=ax.transAxes,
                    ha="center", va="center", fontsize=8, color="C3")
        ax.set_xlabel("speed [m/s]")
        ax.set_ylabel("SCT = E / (3 g D)")
        ax.grid(True)
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    paths = [out_dir / "claims_figures.png"]
    fig.savefig(paths[0], dpi=100)
    plt.close(fig)

    names = ("bI1 [N·s]", "bI2 [N·s]", "bP1 [-]", "bP2 [-]", "bD1 [-]", "bD2 [-]")
    fig, ax = plt.subplots(figsize=(9, 4))
    series = [("thesis (Table 6.2)", THESIS["table_6_2_bounds"])] + [
        (col, summary["tuner"][col]["table_6_2_bounds"]) for col in COLUMNS]
    alt = summary["tuner"].get("walking_goa")
    if alt is not None:  # the other reading of the tuner's step (TUNER_ALT_VARIANT)
        series.append((f"walking-section GOA ({TUNER_ALT_VARIANT!r}), text settings",
                       alt["table_6_2_bounds"]))
    width = 0.8 / len(series)
    for i, (label, vals) in enumerate(series):
        ax.bar(np.arange(6) + (i - (len(series) - 1) / 2) * width, vals, width,
               label=label, color="k" if i == 0 else None, hatch="//" if i == 0 else None,
               alpha=0.9)
    ax.set_xticks(np.arange(6), names)
    ax.set_ylabel("bound (bI: impulse [N·s]; bP, bD: gain scalings [-])")
    ax.set_title(f"Descent at Table 6.1 vs the thesis's Table 6.2 bounds{tag}")
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out_dir / "table6_2_bounds.png")
    fig.savefig(paths[1], dpi=100)
    plt.close(fig)
    return paths


def claim_rows(tuner_runs: dict, ga_runs: dict, alone_tuner: dict, alone_ga: dict,
               mfpt_cols: dict, alone_mfpt: dict, cfg: dict) -> list[dict]:
    """One row per claim: the thesis's value, each column's, the switches one at a time, the
    verdicts and why a column has no finite value."""
    def tuned_minus_ga(col):
        return tuner_runs[col]["tuned_lowest_sct"] - ga_runs[col]["ga_lowest_sct"]

    rows = []

    def reasons(claim, col):
        """Why column ``col`` of ``claim`` has no finite value (None if it has one)."""
        parts = {"tuned_minus_ga_lowest_sct": [tuner_runs[col]["not_measurable"].get(
                     "tuned_lowest_sct"), ga_runs[col]["not_measurable"].get("ga_lowest_sct")],
                 "fig3_3_quadratic": [ga_runs[col]["not_measurable"].get(claim)]}.get(
            claim, [tuner_runs[col]["not_measurable"].get(claim)]
            if claim != "mfpt_sigma_0_01" else [])
        return "; ".join(p for p in parts if p) or None

    def row(claim, measure, values, alone, how, mech_label):
        r = {"claim": claim, "thesis": THESIS[claim], **values, "measured_by": how,
             "appendix_mechanics": mech_label,
             "one_at_a_time": alone,
             "not_measurable": {c: reasons(claim, c) for c in COLUMNS if reasons(claim, c)}}
        r.update(verdict(claim, values))
        r.update(switch_verdict(r))
        rows.append(r)

    for claim in ("ramped_vs_flat_speed_range", "flat_minus_ramped_min_sct",
                  "table_6_2_bounds"):
        row(claim, None, {c: tuner_runs[c][claim] for c in COLUMNS},
            {n: v[claim] for n, v in alone_tuner.items()},
            "tuner.descend at Table 4.1 (ramped, flat) / Table 6.1",
            f"AppendixMechanics.full({TUNER_VARIANT!r})")
        rows[-1]["dynamics_only_text_settings"] = tuner_runs.get("dynamics_only", {}).get(claim)
        rows[-1]["walking_goa_text_settings"] = tuner_runs.get("walking_goa", {}).get(claim)
    row("tuned_minus_ga_lowest_sct", None, {c: tuned_minus_ga(c) for c in COLUMNS},
        {n: alone_tuner[n]["tuned_lowest_sct"] - alone_ga[n]["ga_lowest_sct"]
         for n in alone_ga if n in alone_tuner},
        "tuned ramped curve (Table 4.1) lowest SCT minus GA sweep lowest validated SCT",
        f"tuner AppendixMechanics.full({TUNER_VARIANT!r}), "
        f"GA AppendixMechanics.full({GA_VARIANT!r})")
    rows[-1]["dynamics_only_text_settings"] = (tuned_minus_ga("dynamics_only")
                                               if cfg["dynamics_column"] else None)
    row("fig3_3_quadratic", None, {c: ga_runs[c]["fig3_3_quadratic"] for c in COLUMNS},
        {n: v["fig3_3_quadratic"] for n, v in alone_ga.items()},
        "ga.run_many sweep on the Table 3.2 box, quadratic fit of validated (speed, SCT 3g)",
        f"AppendixMechanics.full({GA_VARIANT!r})")
    rows[-1]["dynamics_only_text_settings"] = ga_runs.get("dynamics_only", {}).get(
        "fig3_3_quadratic")
    secondary = {c: ga_secondary(ga_runs[c]) for c in COLUMNS}
    for claim in GA_SECONDARY:
        row(claim, None, {c: secondary[c][claim] for c in COLUMNS},
            {n: ga_secondary(v)[claim] for n, v in alone_ga.items()},
            "the Fig. 3.3 GA sweep's validated points (fit R², slowest/fastest point) and "
            "their impulses (Fig. 4.1 line)", f"AppendixMechanics.full({GA_VARIANT!r})")
        rows[-1]["not_measurable"] = {c: secondary[c]["not_measurable"][claim] for c in COLUMNS
                                      if claim in secondary[c]["not_measurable"]}
    row("mfpt_sigma_0_01", None, {c: mfpt_cols[c] for c in COLUMNS}, alone_mfpt,
        f"build_table (Grid.strided({cfg['mfpt']['grid_stride']}), 9 PD actions) + "
        "robustness VI + MFPT",
        "AppendixMechanics.full()")
    rows[-1]["dynamics_only_text_settings"] = mfpt_cols.get("dynamics_only")

    return rows


def _print_rows(rows: list[dict], quick: bool) -> None:
    tag = " (quick)" if quick else ""
    print(f"claims audit{tag}:")
    for r in rows:
        vals = "; ".join(f"{c} {_fmt(r[c])}" for c in COLUMNS)
        print(f"- {r['claim']}: thesis {_fmt(r['thesis'])}; {vals} -> {r['verdict']} "
              f"({r['fraction_of_gap_closed']:.0%} of the gap, {r['closest_column']})"
              + (f"; best switch alone {r['best_single_switch']['switch']} "
                 f"{_fmt(r['best_single_switch']['value'])} ({r['switch_verdict']})"
                 if "best_single_switch" in r else ""))


_PART_NAMES = {"tuner": "tuner claims", "ga": "GA claims", "mfpt": "MFPT"}
"""Progress names of the three parts."""
COMBOS = {"text": ("text", "text"), "mechanics": ("app", "text"),
          "settings": ("text", "appendix"), "both": ("app", "appendix")}
"""The four columns: (mechanics, settings), each the text's or the appendix's."""


class _Units:
    """The study's units of work. Each is cached as ``<out>/phases/<kind>_<name>.json`` under
    a key of everything it reads (its config section, seed, mechanics, settings; the
    package's code version is added by ``cached_phase``), so a crashed or stopped run resumes
    at the first unfinished unit; the compiled programs are dropped after each unit."""

    def __init__(self, cfg: dict, out_dir: Path, key):
        import jax

        self.cfg, self.phases = cfg, out_dir / "phases"
        it = cfg["tuner"]["iterations"]
        self.tun = {"text": tuner.DescentSettings.thesis(max_iterations=it),
                    "appendix": tuner.DescentSettings.appendix(max_iterations=it)}
        self.gas = {"text": ga.GAConfig.thesis, "appendix": ga.GAConfig.appendix}
        self.ga_key = jax.random.fold_in(key, 3)
        m, h = cfg["mfpt"], np.asarray(thesis_heights())
        self.probs = {"text": terrain.gaussian(m["sigma"], h),
                      "appendix": monte_carlo_probs(jax.random.fold_in(key, 5), m["sigma"], h,
                                                    n_samples=m["mc_samples"])}

    def unit(self, kind: str, name: str, mechanics, settings, fn):
        key = {"unit": f"{kind}/{name}", "cfg": self.cfg[kind], "seed": self.cfg["seed"],
               "mechanics": repr(mechanics), "settings": settings}
        value = cached_phase(self.phases, f"{kind}_{name}".replace("=", "_"), key, fn,
                             label=f"claims {kind} {name}")
        release_compiled()
        return from_jsonable(value)

    def tuner(self, name, mechanics, sett):
        return self.unit("tuner", name, mechanics, sett,
                         lambda: tuner_claims(ModelParams(mechanics=mechanics), self.tun[sett]))

    def ga(self, name, mechanics, sett):
        return self.unit("ga", name, mechanics, sett, lambda: ga_claims(
            self.ga_key, ModelParams(mechanics=mechanics), self.gas[sett], self.cfg))

    def mfpt(self, name, mechanics, setts):
        """One table (built once) solved under each terrain setting in ``setts``."""
        def fn():
            table = build(ModelParams(mechanics=mechanics), self.cfg)
            return {sett: mfpt_claim(table, self.probs[sett]) for sett in setts}
        return self.unit("mfpt", name, mechanics, list(setts), fn)


def _tuner_columns(u: _Units, dyn) -> tuple[dict, dict]:
    """The tuner's claims in every column, the dynamics-only columns, and one switch at a
    time -> (columns, one at a time)."""
    cfg, app = u.cfg, AppendixMechanics.full(TUNER_VARIANT)
    runs = {col: u.tuner(col, app if mech == "app" else "text", sett)
            for col, (mech, sett) in COMBOS.items()}
    # the nine impact/swing switches alone, with the text outputs (the previous audit's column)
    if cfg["dynamics_column"]:
        runs["dynamics_only"] = u.tuner("dynamics_only", dyn, "text")
        runs["walking_goa"] = u.tuner("walking_goa", AppendixMechanics.full(TUNER_ALT_VARIANT),
                                      "text")
    alone = {}
    if cfg["one_at_a_time"]["tuner"]:
        for name in DYNAMICS:
            alone[name] = u.tuner(f"only_{name}", AppendixMechanics.only(name), "text")
        alone[f"variant={TUNER_VARIANT}"] = u.tuner(
            f"variant={TUNER_VARIANT}", AppendixMechanics(variant=TUNER_VARIANT), "text")
    return runs, alone


def _ga_columns(u: _Units, dyn) -> tuple[dict, dict]:
    """The GA's claims in every column -> (columns, one at a time)."""
    cfg, app = u.cfg, AppendixMechanics.full(GA_VARIANT)
    runs = {col: u.ga(col, app if mech == "app" else "text", sett)
            for col, (mech, sett) in COMBOS.items()}
    if cfg["dynamics_column"]:
        runs["dynamics_only"] = u.ga("dynamics_only", dyn, "text")
    alone = {}
    if cfg["one_at_a_time"]["ga"]:
        for name in DYNAMICS:
            alone[name] = u.ga(f"only_{name}", AppendixMechanics.only(name), "text")
        alone[f"variant={GA_VARIANT}"] = u.ga(
            f"variant={GA_VARIANT}", AppendixMechanics(variant=GA_VARIANT), "text")
    return runs, alone


def _mfpt_columns(u: _Units, dyn) -> tuple[dict, dict]:
    """The MFPT claim in every column (one table per mechanics, solved under both terrain
    settings) -> (columns, one switch at a time)."""
    cfg = u.cfg
    by_mech = {mech: u.mfpt(mech, "appendix" if mech == "app" else "text",
                            ("text", "appendix")) for mech in ("text", "app")}
    cols = {col: by_mech[mech][sett] for col, (mech, sett) in COMBOS.items()}
    alone = {}
    if cfg["one_at_a_time"]["mfpt"]:
        for name in switch_names():
            alone[name] = u.mfpt(f"only_{name}", AppendixMechanics.only(name), ("text",))["text"]
    if cfg["mfpt"]["dynamics_only"]:
        cols["dynamics_only"] = u.mfpt("dynamics_only", dyn, ("text",))["text"]
    return cols, alone


def main(argv=None) -> dict:
    """Run the audit (``--tiny``: the TINY settings, for tests)."""
    cfg, out_dir = parse_config("claims", __doc__.splitlines()[0], CONFIG, QUICK, argv,
                                tiny=TINY, rules=RULES)
    import jax

    t_all = time.perf_counter()
    u = _Units(cfg, out_dir, jax.random.PRNGKey(cfg["seed"]))
    dyn = dynamics_mechanics()
    timing = {}
    cols = {}
    for part, fn in (("tuner", _tuner_columns), ("ga", _ga_columns), ("mfpt", _mfpt_columns)):
        t0 = time.perf_counter()
        cols[part] = fn(u, dyn)
        timing[f"{part}_s"] = time.perf_counter() - t0
        print(f"[claims] {_PART_NAMES[part]}: {timing[f'{part}_s']:.1f} s")
    (tuner_runs, alone_tuner), (ga_runs, alone_ga), (mfpt_cols, alone_mfpt) = (
        cols["tuner"], cols["ga"], cols["mfpt"])

    rows = claim_rows(tuner_runs, ga_runs, alone_tuner, alone_ga, mfpt_cols, alone_mfpt, cfg)
    summary = {"quick": cfg["quick"], "rows": rows, "dynamics_switches": list(DYNAMICS),
               "tuner": tuner_runs, "tuner_one_at_a_time": alone_tuner, "ga": ga_runs,
               "ga_one_at_a_time": {k: {kk: vv for kk, vv in v.items()
                                        if kk not in ("speed", "sct_thesis_3g", "impulse_ns")}
                                    for k, v in alone_ga.items()},
               "mfpt": mfpt_cols, "timing": timing,
               "wall_s": time.perf_counter() - t_all,
               "normalization": "SCT = E / (3 g D) in every column (thesis and today)"}
    summary["figures"] = [p.name for p in plot_figures(summary, out_dir)]
    write_json(out_dir / "summary.json", summary)
    _print_rows(rows, cfg["quick"])
    print(f"wrote {out_dir / 'summary.json'} ({summary['wall_s']:.1f} s)")
    return summary


def _fmt(v):
    if isinstance(v, (list, tuple)):
        return "(" + ", ".join(f"{x:.3g}" for x in v) + ")"
    return f"{v:.3g}"


__all__ = [
    "COLUMNS", "CONFIG", "DYNAMICS", "EXPLAINED_FRACTION", "FIGURE_COLUMNS", "GA_SECONDARY",
    "GA_VARIANT", "QUICK", "RULES", "THESIS", "TINY", "TUNER_ALT_VARIANT", "TUNER_VARIANT",
    "build", "dynamics_mechanics", "ga_claims", "ga_secondary", "gap", "main", "mfpt_claim",
    "plot_figures", "switch_verdict", "tuner_claims", "verdict",
]


if __name__ == "__main__":
    main()
