"""Chapter 3 (and Fig. 4.1-4.3, 4.12): the GA data-collection sweep on the Table 3.2 box.

Weight ratios w_E:w_S log-spaced from 10:1 to 1:43 (w_E + w_S = 10), ``n_seeds`` seeds each,
every run to convergence and validated on 500 states. Writes Fig. 3.3 (SCT vs speed of every
validated point, quadratic fit with R², the frontier), Fig. 4.1-4.3 (impulse and gains vs speed
with linear fits), Fig. 4.12 (mean gain profile next to the thesis's), summary.json and a
history file (ga_history.npz) that ch4_heuristic reads for the selection-pressure analysis.

The sweep is the library's one pooled call (``compassgait.optimize.ga.run_many``), issued per
seed chunk so that a killed run resumes from the finished chunks (results/<name>/chunks/).

    python experiments/ch3_genetic.py [--quick] [--set n_seeds=3] [--out DIR]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from compassgait import thesis
from compassgait.analysis.fits import linear_fit, pareto_front, quadratic_fit
from compassgait.cache import cached_arrays
from compassgait.experiment import parse_config
from compassgait.io import atomic_savez, write_json
from compassgait.model.params import ModelParams
from compassgait.optimize import ga
from compassgait.rows import Rows, get_path

CONFIG = {
    "seed": 0,
    "n_ratios": 11,
    "n_seeds": 5,
    "ratio_max": 10.0,
    "ratio_min": 1.0 / 43.0,
    "n_offspring": 50,
    "max_generations": 100,
    "n_test_states": 3,
    "n_validation": 500,
    "max_step_time_s": 5.0,
}
QUICK = {"n_ratios": 5, "n_seeds": 2, "max_generations": 30, "n_test_states": 2,
         "n_validation": 100}
TINY = {"n_ratios": 2, "n_seeds": 1, "max_generations": 2, "n_test_states": 1,
        "n_validation": 4, "n_offspring": 4, "max_step_time_s": 1.5}
"""Seconds-long settings on top of QUICK (``--tiny``: tests of the orchestration)."""

THESIS = {
    "normalization": "thesis_3g (E / (3 g D))",
    "fig3_3_fit_coefficients": [0.9247, -0.1634, 0.2335],
    "fig3_3_r2": 0.9924,
    "min_point": {"speed": 0.33, "sct": 0.3},
    "max_point": {"speed": 1.25, "sct": 1.5},
    "impulse_speed_r2": 0.9736,
    "n_points": 55,
    "minutes_per_ga_point": 20,
}


def _run_chunks(cfg, out_dir: Path):
    import jax
    from tqdm import tqdm

    params = ModelParams(max_step_time=cfg["max_step_time_s"])
    gcfg = ga.GAConfig.thesis(5.0, n_offspring=cfg["n_offspring"],
                              max_generations=cfg["max_generations"],
                              n_test_states=cfg["n_test_states"],
                              n_validation=cfg["n_validation"])
    we, ws = ga.sweep_weights(cfg["ratio_max"], cfg["ratio_min"], cfg["n_ratios"])
    root = jax.random.PRNGKey(cfg["seed"])
    # a chunk depends on every setting except how many chunks there are (and the quick label)
    chunk_key = {k: v for k, v in cfg.items() if k not in ("n_seeds", "quick")}
    chunks, reused = [], 0
    for s in tqdm(range(cfg["n_seeds"]), desc="GA sweep (seed chunks)"):
        def run(s=s):
            keys = jax.random.split(jax.random.fold_in(root, s), we.size)
            t0 = time.perf_counter()
            res = ga.run_many(keys, params, we, ws, gcfg)
            jax.block_until_ready(res)
            dt = time.perf_counter() - t0
            flat = {k: np.asarray(v) for k, v in vars(res).items() if k != "validation"}
            flat.update({f"val_{k}": np.asarray(v) for k, v in vars(res.validation).items()})
            flat.update(w_energy=we, w_speed=ws, seed=np.full(we.size, s), wall_s=np.array(dt))
            return flat

        flat, was_reused = cached_arrays(out_dir / "chunks", f"seed{s}",
                                         {**chunk_key, "seed_chunk": s}, run,
                                         label=f"ch3 chunk {s}")
        reused += was_reused
        chunks.append(flat)
    if reused:
        print(f"[ch3] resumed {reused} of {cfg['n_seeds']} seed chunks from {out_dir / 'chunks'}")
    merged = {k: np.concatenate([c[k] for c in chunks]) if np.ndim(chunks[0][k]) else
              np.array([c[k] for c in chunks]) for k in chunks[0]}
    return merged, gcfg


def _point_records(h: dict, units: dict) -> list[dict]:
    """One JSON-able record per GA run (weights, seed, validation statistics, genome)."""
    val = h["val_validated"].astype(bool)
    speed = h["val_speed_mean"]
    sct6 = h["val_sct_mean"]
    sct3 = h["val_sct_thesis_3g_mean"]
    points = []
    for i in range(speed.size):
        points.append({
            "w_energy": float(h["w_energy"][i]), "w_speed": float(h["w_speed"][i]),
            "seed": int(h["seed"][i]), "validated": bool(val[i]),
            "n_failed": int(h["val_n_failed"][i]),
            "speed": float(speed[i]), "speed_median": float(h["val_speed_median"][i]),
            "speed_std": float(h["val_speed_std"][i]),
            "energy": float(h["val_energy_mean"][i]),
            "energy_median": float(h["val_energy_median"][i]),
            "energy_std": float(h["val_energy_std"][i]),
            "sct": float(sct6[i]), "sct_median": float(h["val_sct_median"][i]),
            "sct_std": float(h["val_sct_std"][i]),
            "sct_thesis_3g": float(sct3[i]),
            "impulse": float(h["genome"][i, ga.IMPULSE_INDEX]),
            "kp": h["genome"][i, ga.KP_SLICE].tolist(), "kd": h["genome"][i, ga.KD_SLICE].tolist(),
            "kp_per_deg": units["kp"][i].tolist(), "kd_per_deg": units["kd"][i].tolist(),
            "n_generations": int(h["n_generations"][i]), "converged": bool(h["converged"][i]),
            "final_cost": float(h["best_cost"][i, -1]),
        })
    return points


def _figures(out_dir: Path, plt, summary: dict, s, c3, front, imp, kp_pd, kd_pd,
             tag: str) -> None:
    """Figs. 3.3, 4.1-4.3 and 4.12 from the validated points: speed s [m/s], SCT (3g) c3,
    the frontier's indices, impulse [N s] and the gain profiles per sector [N m/deg]."""
    xs = np.linspace(s.min(), s.max(), 100)
    # Fig. 3.3
    fig, ax = plt.subplots(figsize=(6, 4.5))
    ax.plot(s, c3, "b.", label="GA points (validated)")
    fq = summary["quadratic_fit_thesis_3g"]
    ax.plot(xs, np.polyval(fq["coefficients"], xs), "b-",
            label=f"quadratic fit, R²={fq['r2']:.4f}")
    ax.plot(s[front], c3[front], "g--", label="frontier")
    tc = THESIS["fig3_3_fit_coefficients"]
    xt = np.linspace(0.33, 1.25, 100)
    ax.plot(xt, np.polyval(tc, xt), "k:", label="thesis fit (R²=0.9924)")
    ax.set_xlabel("step speed [m/s]")
    ax.set_ylabel("SCT = E/(3 g D) (thesis normalisation)")
    ax.set_title("Fig. 3.3: GA solutions in energy-speed space" + tag)
    ax.legend(fontsize=8)
    ax.grid(True)
    fig.tight_layout()
    fig.savefig(out_dir / "fig3_3_tradeoff.png", dpi=120)
    plt.close(fig)

    # Fig. 4.1-4.3
    fig, ax = plt.subplots(figsize=(6, 4.5))
    ax.plot(s, imp, "g.")
    fi = summary["impulse_fit"]
    ax.plot(xs, np.polyval(fi["coefficients"], xs), "k-",
            label=f"linear fit, R²={fi['r2']:.4f} (thesis 0.9736)")
    ax.set_xlabel("step speed [m/s]")
    ax.set_ylabel("push-off impulse [N·s]")
    ax.set_title("Fig. 4.1: impulse vs speed" + tag)
    ax.legend()
    ax.grid(True)
    fig.tight_layout()
    fig.savefig(out_dir / "fig4_1_impulse.png", dpi=120)
    plt.close(fig)
    for name, arr, unit, fname in (("KP", kp_pd, "N·m/deg", "fig4_2_kp.png"),
                                   ("KD", kd_pd, "N·m·s/deg", "fig4_3_kd.png")):
        fig, ax = plt.subplots(figsize=(6, 4.5))
        for k in range(10):
            ax.plot(s, arr[:, k], ".", label=f"sector {k}")
        ax.set_xlabel("step speed [m/s]")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.set_title(f"Fig. 4.{2 if name == 'KP' else 3}: {name} schedule vs speed{tag}")
        ax.legend(fontsize=6, ncol=2)
        ax.grid(True)
        fig.tight_layout()
        fig.savefig(out_dir / fname, dpi=120)
        plt.close(fig)

    # Fig. 4.12
    lower = [-1.25] + list(thesis.SECTOR_BOUNDS)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    ax.plot(lower, kp_pd.mean(0), "bo-", label="KP, this run's mean")
    ax.plot(lower, kd_pd.mean(0), "ro-", label="KD, this run's mean")
    ax.plot(lower, thesis.RAMPED_KP_PER_DEG, "b^:", label="KP, thesis Fig. 4.12")
    ax.plot(lower, thesis.RAMPED_KD_PER_DEG, "r^:", label="KD, thesis Fig. 4.12")
    ax.set_xlabel("sector lower bound of alpha / alpha_des (first sector: below -1)")
    ax.set_ylabel("gain [N·m/deg] or [N·m·s/deg]")
    ax.set_title(f"Fig. 4.12: mean gain profile of {kp_pd.shape[0]} GA runs{tag}")
    ax.legend(fontsize=8)
    ax.grid(True)
    fig.tight_layout()
    fig.savefig(out_dir / "fig4_12_profile.png", dpi=120)
    plt.close(fig)


def _few_points_figure(out_dir: Path, plt, speed, sct3, tag: str) -> None:
    """Fig. 3.3 with too few validated points for the fits: the points alone, labelled."""
    fig, ax = plt.subplots(figsize=(6, 4.5))
    ax.plot(speed, sct3, "b.", label="GA points (validated)")
    ax.set_title(f"Fig. 3.3: {np.size(speed)} validated GA points, too few for the "
                 f"quadratic fit{tag}", fontsize=9)
    ax.set_xlabel("step speed [m/s]")
    ax.set_ylabel("SCT = E/(3 g D) (thesis normalisation)")
    ax.legend(fontsize=8)
    ax.grid(True)
    fig.tight_layout()
    fig.savefig(out_dir / "fig3_3_tradeoff.png", dpi=120)
    plt.close(fig)


def main(argv=None) -> int:

    cfg, out_dir = parse_config("ch3_genetic", __doc__.splitlines()[0], CONFIG, QUICK, argv,
                                tiny=TINY)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = time.perf_counter()
    h, gcfg = _run_chunks(cfg, out_dir)
    wall = time.perf_counter() - t0
    units = ga.genome_thesis_units(h["genome"])
    val = h["val_validated"].astype(bool)
    speed = h["val_speed_mean"]
    sct6 = h["val_sct_mean"]
    sct3 = h["val_sct_thesis_3g_mean"]
    points = _point_records(h, units)
    summary = {"points": points, "n_points": len(points), "n_validated": int(val.sum()),
               "units": {"speed": "m/s", "energy": "J", "impulse": "N·s", "kp": "N·m/rad",
                         "kd": "N·m·s/rad", "sct": "E/(M g D), M = 6 kg",
                         "sct_thesis_3g": "E/(3 g D) (the thesis's figures)"},
               "thesis": THESIS, "wall_s": wall,
               "sweep_compute_s": float(np.sum(h["wall_s"])),
               "generations": {"mean": float(h["n_generations"].mean()),
                               "max": int(h["n_generations"].max()),
                               "converged_fraction": float(h["converged"].mean())}}
    if val.sum() >= 3:
        s, c6, c3 = speed[val], sct6[val], sct3[val]
        summary["quadratic_fit"] = {**quadratic_fit(s, c6), "normalization": "total_mass"}
        summary["quadratic_fit_thesis_3g"] = {**quadratic_fit(s, c3),
                                             "normalization": "thesis_3g"}
        front = pareto_front(s, c6)
        summary["frontier"] = {"speed": s[front].tolist(), "sct": c6[front].tolist(),
                               "sct_thesis_3g": c3[front].tolist()}
        summary["speed_range"] = [float(s.min()), float(s.max())]
        i_lo, i_hi = int(np.argmin(s)), int(np.argmax(s))
        summary["min_point"] = {"speed": float(s[i_lo]), "sct": float(c6[i_lo]),
                                "sct_thesis_3g": float(c3[i_lo])}
        summary["max_point"] = {"speed": float(s[i_hi]), "sct": float(c6[i_hi]),
                                "sct_thesis_3g": float(c3[i_hi])}
        imp = h["genome"][val, ga.IMPULSE_INDEX]
        summary["impulse_fit"] = linear_fit(s, imp)
        kp_pd, kd_pd = units["kp"][val], units["kd"][val]
        summary["kp_fits_per_deg"] = [linear_fit(s, kp_pd[:, k]) for k in range(10)]
        summary["kd_fits_per_deg"] = [linear_fit(s, kd_pd[:, k]) for k in range(10)]
        summary["mean_profile_per_deg"] = {"kp": kp_pd.mean(0).tolist(),
                                           "kd": kd_pd.mean(0).tolist(),
                                           "n_profiles": int(val.sum())}
        summary["thesis_profile_per_deg"] = {"kp": list(thesis.RAMPED_KP_PER_DEG),
                                             "kd": list(thesis.RAMPED_KD_PER_DEG)}

        _figures(out_dir, plt, summary, s, c3, front, imp, kp_pd, kd_pd,
                 " [quick]" if cfg["quick"] else "")
    else:  # too few validated points for the fits: still draw what there is (labelled)
        _few_points_figure(out_dir, plt, speed[val], sct3[val],
                           " [quick]" if cfg["quick"] else "")

    # a representative run's history for the selection-pressure analysis of ch4
    atomic_savez(out_dir / "ga_history.npz", best_genome=h["best_genome"],
                 best_cost=h["best_cost"], n_generations=h["n_generations"],
                 converged=h["converged"], mutation_std=np.asarray(gcfg.mutation_std),
                 w_energy=h["w_energy"], validated=val)
    write_json(out_dir / "summary.json", summary)
    print(f"{len(points)} GA runs, {int(val.sum())} validated, wall {wall:.1f} s -> {out_dir}")
    if "quadratic_fit" in summary:
        print(f"quadratic fit (M=6 kg): {summary['quadratic_fit']}; impulse R² "
              f"{summary['impulse_fit']['r2']:.4f}")
    return 0


def report_rows(s: dict) -> list[dict]:
    """The reported numbers of this experiment's ``summary.json`` (rows of
    :mod:`compassgait.rows`, for ``summary.md`` and ``record.json``)."""
    th = s.get("thesis", {}) if isinstance(s.get("thesis"), dict) else {}
    rows = Rows("ch3_genetic")
    row = rows.row
    for p in ("min_point", "max_point"):
        row(f"GA {p.replace('_', ' ')} (speed m/s, SCT 3g)",
            {"speed": get_path(s, f"{p}.speed"), "sct": get_path(s, f"{p}.sct_thesis_3g")},
            thesis=th.get(p), note="Fig. 3.3", explained_in=("results_ch34", "fidelity_ch34"))
    row("Fig. 3.3 quadratic fit (3g)", get_path(s, "quadratic_fit_thesis_3g.coefficients"),
        thesis=th.get("fig3_3_fit_coefficients"), note="SCT(3g) = c0 S² + c1 S + c2",
        explained_in=("results_ch34", "fidelity_ch34"))
    row("Fig. 3.3 quadratic fit R² (3g)", get_path(s, "quadratic_fit_thesis_3g.r2"),
        thesis=th.get("fig3_3_r2"), explained_in=("results_ch34",))
    row("GA points", s.get("n_points"), thesis=th.get("n_points"),
        explained_in=("results_ch34",))
    row("GA points validated", s.get("n_validated"), note="500-state validation",
        explained_in=("results_ch34",))
    row("minutes per GA point", (s.get("wall_s") or 0) / 60 / max(1, s.get("n_points") or 1),
        thesis=th.get("minutes_per_ga_point"), note="wall time (thesis: its own hardware)",
        explained_in=("performance_ch34",))
    return rows.rows


__all__ = [
    "CONFIG", "QUICK", "THESIS", "TINY", "main", "report_rows",
]


if __name__ == "__main__":
    sys.exit(main())
