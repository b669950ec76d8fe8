"""Beyond the thesis: the GA frontier and gain profile across leg-to-hip mass ratios.

The thesis asks whether "different mass ratios between the legs and main body may change some
aspect of the representative 'ramped' gain profile". For leg-to-hip mass ratios
r = m / m_h log-spaced over [ratio_min, ratio_max], in two families -- constant total mass
(2 m + m_h = 6 kg) and constant hip mass (m_h = 2 kg) -- the chapter-3 GA sweep (weight ratios
10:1 .. 1:43, Table 3.1/3.2 settings, same test box and bounds for every model) runs for every
model in ONE jitted call, :func:`compassgait.optimize.ga.run_models`: ``lax.map`` over the
stacked ``ModelParams``, each model's runs through the pooled evaluator together (identical
runs to :func:`compassgait.optimize.ga.run_many` per model).

Per model it reports:

* the frontier (Fig. 3.3): validated (speed, SCT) points, their quadratic fit, the Pareto front,
  and the fitted SCT at common speeds;
* the mean gain profile (Fig. 4.12) over validated runs, and whether it is ramped: the slope of
  a straight line through KP and KD over the sectors before the target (r = alpha / alpha_des
  in [-1, 1), sectors 1..8), KP rising (> 0) and KD falling (< 0), plus the Pearson correlation
  with the thesis's profile;
* the impulse-speed line (Fig. 4.1): slope, intercept and R² of P vs speed.

SCT here is E / (M g D) with M the model's own total mass. Writes ``mass_ratio.png``,
``summary.json``, ``config.json``.

    python experiments/mass_ratio.py [--quick] [--out DIR]
"""

from __future__ import annotations

import time

import numpy as np

from compassgait import thesis
from compassgait.analysis.fits import linear_fit, pareto_front, quadratic_fit
from compassgait.experiments._beyond import parse
from compassgait.io import write_json
from compassgait.model.params import ModelParams, stack_params
from compassgait.optimize import ga

CONFIG = {
    "seed": 0,
    "n_mass_ratios": 6,
    "ratio_min": 0.1,
    "ratio_max": 2.0,
    "total_mass_kg": 6.0,
    "hip_mass_kg": 2.0,
    "n_weights": 11,
    "n_seeds": 5,
    "n_offspring": 50,
    "max_generations": 100,
    "n_test_states": 3,
    "n_validation": 500,
    "max_step_time_s": 5.0,
    "common_speeds": [0.5, 0.7, 0.9],
}
QUICK = {"n_weights": 4, "n_seeds": 2, "max_generations": 25, "n_test_states": 2,
         "n_validation": 50, "max_step_time_s": 2.0}
TINY = {"n_mass_ratios": 2, "n_weights": 2, "n_seeds": 1, "n_offspring": 4,
        "max_generations": 2, "n_test_states": 1, "n_validation": 4, "max_step_time_s": 1.5}
"""Seconds-long settings on top of QUICK (``--tiny``: tests; numbers meaningless)."""

RAMP_SECTORS = slice(1, 9)
"""Sectors with r = alpha / alpha_des in [-1, 1): the approach to the target."""


def mass_models(cfg) -> tuple[list, list]:
    """(list of ModelParams, list of {family, ratio, leg_mass, hip_mass}) for both families."""

    ratios = np.geomspace(cfg["ratio_min"], cfg["ratio_max"], int(cfg["n_mass_ratios"]))
    models, meta = [], []
    for r in ratios:
        mh = cfg["total_mass_kg"] / (2 * r + 1)
        models.append(ModelParams(leg_mass=r * mh, hip_mass=mh,
                                  max_step_time=cfg["max_step_time_s"]))
        meta.append({"family": "constant_total_mass", "ratio": float(r),
                     "leg_mass": float(r * mh), "hip_mass": float(mh)})
    for r in ratios:
        mh = cfg["hip_mass_kg"]
        models.append(ModelParams(leg_mass=r * mh, hip_mass=mh,
                                  max_step_time=cfg["max_step_time_s"]))
        meta.append({"family": "constant_hip_mass", "ratio": float(r),
                     "leg_mass": float(r * mh), "hip_mass": float(mh)})
    return models, meta


def ramp_slopes(kp, kd) -> tuple[float, float]:
    """Least-squares slopes of KP and KD [per sector, relative to their mean] over
    :data:`RAMP_SECTORS` (KP rising: > 0; KD falling: < 0)."""
    idx = np.arange(kp.shape[-1])[RAMP_SECTORS].astype(float)
    out = []
    for g in (kp, kd):
        y = np.asarray(g)[RAMP_SECTORS]
        slope = np.polyfit(idx, y, 1)[0]
        out.append(float(slope / np.mean(y)) if np.mean(y) != 0 else float("nan"))
    return out[0], out[1]


def _model_row(info: dict, ok, speed, sct, units: dict, common_speeds) -> dict:
    """One model's record: its validated GA gaits (speed [m/s], SCT), mean gain profiles
    per sector [N m/deg], their ramp slopes and correlation with the thesis's Fig. 4.12,
    the frontier and its quadratic fit, and the impulse-speed line (Fig. 4.1)."""
    row = dict(info, n_runs=int(ok.size), n_validated=int(ok.sum()),
               speeds=speed[ok].tolist(), scts=sct[ok].tolist())
    if ok.sum() >= 1:
        kp = units["kp"][ok].mean(0)
        kd = units["kd"][ok].mean(0)
        s_kp, s_kd = ramp_slopes(kp, kd)
        row.update(
            kp_profile_per_deg=kp.tolist(), kd_profile_per_deg=kd.tolist(),
            kp_ramp_slope_rel=s_kp, kd_ramp_slope_rel=s_kd,
            ramped=bool(s_kp > 0 and s_kd < 0),
            kp_corr_thesis=float(np.corrcoef(kp, thesis.RAMPED_KP_PER_DEG)[0, 1])
            if np.std(kp) > 0 else None,
            kd_corr_thesis=float(np.corrcoef(kd, thesis.RAMPED_KD_PER_DEG)[0, 1])
            if np.std(kd) > 0 else None,
            speed_range=[float(speed[ok].min()), float(speed[ok].max())],
            min_sct=float(sct[ok].min()))
        front = pareto_front(speed[ok], sct[ok])
        row["pareto_front"] = [[float(speed[ok][i]), float(sct[ok][i])] for i in front]
    if ok.sum() >= 4:
        q = quadratic_fit(speed[ok], sct[ok])
        row["frontier_fit"] = q
        lo, hi = row["speed_range"]
        row["sct_at_common_speeds"] = {
            str(v): float(np.polyval(q["coefficients"], v)) if lo <= v <= hi else None
            for v in common_speeds}
        lf = linear_fit(speed[ok], units["impulse"][ok])
        row["impulse_speed_fit"] = {"slope_ns_per_mps": lf["coefficients"][0],
                                    "intercept_ns": lf["coefficients"][1], "r2": lf["r2"]}
    return row


def _figure(path, plt, rows: list, fams: list, validated, speed, impulse, quick: bool) -> None:
    """Per family: the gaits and their fits, the mean KP and KD profiles, impulse vs speed."""
    fig, axes = plt.subplots(2, 4, figsize=(17, 7.5), squeeze=False)
    cmap = plt.get_cmap("viridis")
    for fi, fam in enumerate(fams):
        fr = [r for r in rows if r["family"] == fam]
        for j, r in enumerate(fr):
            col = cmap(j / max(len(fr) - 1, 1))
            lab = f"r={r['ratio']:.2g}"
            if r["n_validated"] == 0:
                continue
            axes[fi, 0].plot(r["speeds"], r["scts"], "o", color=col, ms=3, label=lab)
            if "frontier_fit" in r:
                xs = np.linspace(*r["speed_range"], 50)
                axes[fi, 0].plot(xs, np.polyval(r["frontier_fit"]["coefficients"], xs),
                                 color=col)
            axes[fi, 1].plot(r["kp_profile_per_deg"], "-o", color=col, ms=3, label=lab)
            axes[fi, 2].plot(r["kd_profile_per_deg"], "-o", color=col, ms=3, label=lab)
            m = rows.index(r)
            ok = validated[m]
            axes[fi, 3].plot(speed[m][ok], impulse[m][ok], "o", color=col, ms=3,
                             label=lab)
        axes[fi, 1].plot(thesis.RAMPED_KP_PER_DEG, "k--", label="thesis")
        axes[fi, 2].plot(thesis.RAMPED_KD_PER_DEG, "k--", label="thesis")
        sector = "controller sector (1-8: alpha / alpha_des in [-1, 1); 9: past the target)"
        for a, (xl, yl, tl) in zip(axes[fi], [
                ("speed [m/s]", "SCT = E / (M g D), M = the model's total mass [-]",
                 "validated GA gaits and their quadratic fit"),
                (sector, "mean KP [N·m/deg]", "mean KP profile (thesis: Fig. 4.12)"),
                (sector, "mean KD [N·m·s/deg]", "mean KD profile (thesis: Fig. 4.12)"),
                ("speed [m/s]", "impulse P [N·s]", "impulse vs speed (thesis: Fig. 4.1)")],
                strict=True):
            a.set_xlabel(xl, fontsize=8)
            a.set_ylabel(yl, fontsize=8)
            a.set_title(f"{fam.replace('_', ' ')}: {tl}", fontsize=8)
        axes[fi, 1].legend(fontsize=7)
    fig.suptitle("Chapter-3 GA sweep at leg-to-hip mass ratios r = m / m_h"
                 + (" [quick]" if quick else ""), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _answer(rows: list, fams: list) -> dict:
    """Per family, per ratio: ramped or not, the ramp slopes, lowest SCT, speed range and
    the impulse-speed fit."""
    answer = {}
    for fam in fams:
        fr = [r for r in rows if r["family"] == fam and "kp_ramp_slope_rel" in r]
        answer[fam] = {
            "ratios": [r["ratio"] for r in fr],
            "ramped": [r["ramped"] for r in fr],
            "kp_ramp_slope_rel": [r["kp_ramp_slope_rel"] for r in fr],
            "kd_ramp_slope_rel": [r["kd_ramp_slope_rel"] for r in fr],
            "min_sct": [r["min_sct"] for r in fr],
            "speed_range": [r["speed_range"] for r in fr],
            "impulse_speed_r2": [r.get("impulse_speed_fit", {}).get("r2") for r in fr],
            "impulse_speed_slope": [r.get("impulse_speed_fit", {}).get("slope_ns_per_mps")
                                    for r in fr],
        }
    return answer


def main(argv=None) -> dict:
    """Run the experiment (``--tiny``: the TINY settings, for tests)."""
    cfg, out_dir = parse("mass_ratio", __doc__, CONFIG, QUICK, TINY, argv)
    import jax
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    models, meta = mass_models(cfg)
    stacked = stack_params(models)
    gcfg = ga.GAConfig.thesis(5.0, n_offspring=cfg["n_offspring"],
                              max_generations=cfg["max_generations"],
                              n_test_states=cfg["n_test_states"],
                              n_validation=cfg["n_validation"])
    we1, ws1 = ga.sweep_weights(n_ratios=int(cfg["n_weights"]))
    S = int(cfg["n_seeds"])
    we, ws = np.repeat(we1, S), np.repeat(ws1, S)
    keys = jax.random.split(jax.random.PRNGKey(cfg["seed"]), we.size)

    t0 = time.perf_counter()
    res = ga.run_models(keys, stacked, we, ws, gcfg)
    jax.block_until_ready(res)
    wall = time.perf_counter() - t0

    units = ga.genome_thesis_units(np.asarray(res.genome))  # [M, R, ...]
    validated = np.asarray(res.validation.validated, bool)
    speed = np.asarray(res.validation.speed_mean)
    sct = np.asarray(res.validation.sct_mean)
    ramp_ref = ramp_slopes(np.asarray(thesis.RAMPED_KP_PER_DEG),
                           np.asarray(thesis.RAMPED_KD_PER_DEG))
    rows = [_model_row(info, validated[m], speed[m], sct[m],
                       {k: v[m] for k, v in units.items()}, cfg["common_speeds"])
             for m, info in enumerate(meta)]
    fams = ["constant_total_mass", "constant_hip_mass"]
    _figure(out_dir / "mass_ratio.png", plt, rows, fams, validated, speed, units["impulse"],
            cfg["quick"])
    answer = _answer(rows, fams)
    summary = {"quick": cfg["quick"], "wall_s": wall, "n_models": len(models),
               "runs_per_model": int(we.size),
               "thesis_profile_ramp_slopes_rel": {"kp": ramp_ref[0], "kd": ramp_ref[1]},
               "answer": answer, "models": rows}
    write_json(out_dir / "summary.json", summary)
    print(f"[mass_ratio] {len(models)} models x {we.size} GA runs in one call: {wall:.1f} s")
    for fam in fams:
        a = answer[fam]
        print(f"  {fam}: ramped {a['ramped']}, min SCT {np.round(a['min_sct'], 3).tolist()}, "
              f"impulse-speed R2 {a['impulse_speed_r2']}")
    return summary


__all__ = ["CONFIG", "QUICK", "TINY", "main", "mass_models", "ramp_slopes"]
