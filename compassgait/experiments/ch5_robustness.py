"""Chapter 5: robustness value iteration and MFPT vs terrain roughness (Fig. 5.6).

The thesis's plain PD controller (KP 10 N·m/deg, KD 1 N·m·s/deg, P 2 N·s) with the 9 step sizes
as actions; the transition table on the Table 5.1 grid (``--quick``: every other grid value
per axis); robustness VI (Eq. 5.3, gamma 0.9) and the MFPT (Eq. 5.2) for >= 12 roughness
values in one ``jax.vmap``-ed call; the thesis's asynchronous on-trajectory learning curve
against synchronous VI; every sigma's policy learnt again as the thesis learnt it (§5.4:
asynchronous VI, the MFPT every 10,000 steps, stopped when three successive MFPTs vary by
less than 5 %; config ``thesis_stop``); a Monte Carlo walk check on the chain.

Writes results/ch5_robustness/{fig5_6_mfpt_vs_sigma.png, learning_curve.png, summary.json,
config.json} and caches the table as table.npz (reused when its hash matches).
"""

from __future__ import annotations

import time

from compassgait import terrain, thesis
from compassgait.control.heuristic import robustness_actions
from compassgait.experiment import parse_config
from compassgait.io import write_json
from compassgait.mdp import Grid, build_table
from compassgait.mdp.costs import robustness_cost
from compassgait.mdp.learning import (
    async_value_iteration,
    async_vi_thesis_stop,
    stable_window_end,
)
from compassgait.mdp.mfpt import mfpt, mfpt_batch
from compassgait.mdp.operator import TransitionOperator
from compassgait.mdp.value_iteration import value_iteration
from compassgait.mdp.walk import walk
from compassgait.model.params import ModelParams
from compassgait.rows import Rows, fmt_value, get_path, inf_text

CONFIG = {
    "grid_stride": 1,  # 1 = the full Table 5.1 grid; 2 = every other value per axis
    "max_step_time_s": 5.0,
    "chunk_size": 65536,
    "table_path": None,  # default <out>/table.npz
    # the thesis's roughness sweep (Fig. 5.6): 12 sigmas from 0.00375 to 0.0125 m
    "sigmas": {"start": thesis.ROUGHNESS_SWEEP_M[0], "stop": thesis.ROUGHNESS_SWEEP_M[1],
               "num": 12},
    "gamma": thesis.GAMMA,
    "tol": 1e-10,
    "async": {"sigma": 0.01, "n_steps": 2_000_000, "record_every": 50_000, "seed": 0},
    # every sigma's policy also learnt as the thesis did (§5.4): asynchronous VI, the MFPT
    # every 1e4 steps, stopped once three successive MFPTs vary by < 5 % (False: skip)
    "thesis_stop": {"enabled": True, "check_every": thesis.MFPT_CHECK_EVERY_STEPS,
                    "max_steps": 500_000, "seed": 2},
    "walk": {"n_walkers": 200, "max_steps": 200_000, "seed": 1},
}
QUICK = {
    "grid_stride": 2,
    "async": {"n_steps": 200_000, "record_every": 10_000},
    "thesis_stop": {"max_steps": 200_000},
    "walk": {"n_walkers": 200, "max_steps": 50_000},
}
TINY = {"grid_stride": 6, "max_step_time_s": 1.5, "chunk_size": 512, "sigmas": {"num": 3},
        "async": {"n_steps": 2000, "record_every": 1000},
        "thesis_stop": {"check_every": 1000, "max_steps": 4000},
        "walk": {"n_walkers": 4, "max_steps": 100}}
"""Seconds-long settings on top of QUICK (``--tiny``: tests of the orchestration)."""

THESIS_STATEMENT = ("Thesis (ch. 5/6): at sigma = 0.01 m the walker covers on the order of a "
                    "kilometre (MFPT ~1e3 steps);\nByl & Tedrake (2009) report up to ~1e14 "
                    "steps at low roughness. Thesis data (Fig. 5.6) not tabulated.")


def main(argv=None) -> dict:
    """Run the experiment (``--tiny``: the TINY settings, for tests)."""
    cfg, out = parse_config("ch5_robustness", __doc__.splitlines()[0], CONFIG, QUICK, argv,
                                tiny=TINY)

    import numpy as np

    params = ModelParams(max_step_time=float(cfg["max_step_time_s"]))
    grid = Grid.strided(cfg["grid_stride"])
    actions = robustness_actions()
    path = cfg["table_path"] or str(out / "table.npz")
    t0 = time.perf_counter()
    table = build_table(params, grid, actions, path=path, chunk_size=int(cfg["chunk_size"]))
    build_s = time.perf_counter() - t0
    print(f"table {tuple(table.next_index.shape)} ready in {build_s:.1f} s ({path})")

    sc = cfg["sigmas"]
    sigmas = np.linspace(sc["start"], sc["stop"], int(sc["num"]))
    cost = robustness_cost(table)
    gamma, tol = float(cfg["gamma"]), float(cfg["tol"])

    # one operator for the table, one batched VI over every sigma (each problem runs its own
    # loop to its own convergence), then the MFPTs of the B policies
    probs_all = np.stack([np.asarray(terrain.gaussian_probs(s, table.heights))
                          for s in sigmas])
    t0 = time.perf_counter()
    op = TransitionOperator.from_table(table)
    vi = value_iteration(table, probs_all, cost, gamma=gamma, tol=tol, operator=op)
    pol, iters, resid = vi.policy, vi.iterations, vi.residual
    mres = mfpt_batch(table, probs_all, pol)
    mf, oml = mres.mfpt, mres.one_minus_lambda2
    sweep_s = time.perf_counter() - t0
    mf, oml = np.asarray(mf), np.asarray(oml)
    for s, m in zip(sigmas, mf, strict=True):
        print(f"sigma {s:.5f} m: MFPT {m:.4g} steps")
    print(f"batched VI + MFPT over {sigmas.size} sigmas: {sweep_s:.1f} s")

    # the thesis's own convergence rule (§5.4) for every sigma
    ts_rec, ts_mf = _thesis_stop(cfg["thesis_stop"], table, sigmas, probs_all, cost, gamma)
    _fig5_6(out / "fig5_6_mfpt_vs_sigma.png", sigmas, mf, ts_mf, cfg)
    asy = _async_curve(out / "learning_curve.png", cfg["async"], table, cost, gamma, tol,
                       cfg["quick"])
    walk_summary = _walk_check(cfg["walk"], table, sigmas, pol)
    summary = {
        "quick": cfg["quick"],
        "table_shape": list(table.next_index.shape), "table_seconds": build_s,
        "table_spec_hash": table.spec_hash,
        "fraction_fallen_steps": float(np.asarray(table.fallen)[1:].mean()),
        "fraction_fall_state_successors": float((np.asarray(table.next_index)[1:] == 0).mean()),
        "sigmas_m": sigmas, "mfpt_steps": mf, "one_minus_lambda2": oml,
        "lambda2": 1.0 - oml, "vi_iterations": np.asarray(iters),
        "vi_residual": np.asarray(resid), "sweep_seconds": sweep_s,
        "async": asy,
        "thesis_stop": ts_rec,
        "walk": walk_summary,
        "thesis_statement": THESIS_STATEMENT,
    }
    write_json(out / "summary.json", summary)
    print(f"wrote {out}")
    return summary


def _thesis_stop(ts: dict, table, sigmas, probs_all, cost, gamma: float):
    """The thesis's stopping rule (§5.4) at every sigma: asynchronous on-trajectory
    learning, the MFPT every ``check_every`` steps, stopped when the last three vary by
    < 5 %. Returns (the record's ``thesis_stop`` entry, the MFPTs [B] at the stops)."""
    import jax
    import numpy as np

    ts_rec: dict = {"enabled": bool(ts["enabled"])}
    ts_mf = np.full(sigmas.size, np.nan)
    if ts["enabled"]:
        t0 = time.perf_counter()
        k_ts = jax.random.PRNGKey(int(ts["seed"]))
        runs = [async_vi_thesis_stop(jax.random.fold_in(k_ts, i), table, p, cost,
                                     int(ts["max_steps"]), check_every=int(ts["check_every"]),
                                     gamma=gamma)
                for i, p in enumerate(probs_all)]
        ts_mf = np.array([r.mfpt_steps for r in runs])
        ts_rec.update(
            check_every=int(ts["check_every"]), n_checks=thesis.MFPT_STOP_CHECKS,
            rel_tol=thesis.MFPT_STOP_REL_TOL, max_steps=int(ts["max_steps"]),
            converged=[bool(r.converged) for r in runs],
            stop_step=[int(r.stop_step) for r in runs], mfpt_steps=ts_mf,
            checks=[np.asarray(r.check_mfpt) for r in runs],
            seconds=time.perf_counter() - t0)
        for s, r in zip(sigmas, runs, strict=True):
            print(f"sigma {s:.5f} m, thesis's stop rule: MFPT {r.mfpt_steps:.4g} steps at "
                  f"step {r.stop_step}" + ("" if r.converged else " (rule never fired)"))
    return ts_rec, ts_mf


def _fig5_6(path, sigmas, mf, ts_mf, cfg: dict) -> None:
    """Fig. 5.6: the QSD MFPT per sigma, the thesis-stop MFPTs, the thesis's statement."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    ts = cfg["thesis_stop"]
    fig, ax = plt.subplots(figsize=(7.5, 5.4))
    finite = np.isfinite(mf)
    both = np.concatenate([mf[finite], ts_mf[np.isfinite(ts_mf)]])
    ylo = min(1e2, np.min(both) / 3) if both.size else 1e2
    yhi = max(1e4, np.max(both) * 30) if both.size else 1e6
    ax.set_yscale("log")
    ax.set_ylim(ylo, yhi)
    ax.plot(sigmas[finite], mf[finite], "o-", label="this reproduction (QSD MFPT)")
    if np.any(np.isfinite(ts_mf)):
        ok = np.isfinite(ts_mf)
        ax.plot(sigmas[ok], ts_mf[ok], "s--", color="C2", mfc="none",
                label=f"asynchronous VI stopped by the thesis's rule (MFPT every "
                      f"{int(ts['check_every']):,} steps, {thesis.MFPT_STOP_CHECKS} within "
                      f"{thesis.MFPT_STOP_REL_TOL:.0%})")
    # the thesis states one value (~1e3 steps at sigma = 0.01 m, Fig. 5.6 text): one point,
    # not a line across every sigma
    ax.plot([0.01], [1e3], marker="D", ms=8, mfc="none", mec="k", ls="",
            label="thesis: ~1e3 steps at sigma = 0.01 m (statement)")
    ax.set_ylim(ylo, yhi)
    pad = 0.04 * (sigmas.max() - sigmas.min() + 1e-12)
    ax.set_xlim(sigmas.min() - pad, sigmas.max() + pad)  # arrows do not widen the limits
    if np.any(~finite):  # off the scale: arrows pointing out of the top, not data at some y
        from matplotlib.lines import Line2D

        for s_inf in sigmas[~finite]:
            ax.annotate("", xy=(s_inf, 1.0), xycoords=("data", "axes fraction"),
                        xytext=(s_inf, 0.86), textcoords=("data", "axes fraction"),
                        arrowprops={"arrowstyle": "-|>", "color": "C3", "lw": 1.5})
        ax.text(float(np.mean(sigmas[~finite])), 0.84, "MFPT = ∞ (off the scale)",
                transform=ax.get_xaxis_transform(), ha="center", va="top", fontsize=8,
                color="C3")
        handles, _ = ax.get_legend_handles_labels()
        handles.append(Line2D([], [], color="C3", marker="^", ls="", markersize=7,
                              label="MFPT = ∞: a never-falling closed class on the chain "
                                    "(arrow at the top)"))
        ax.legend(handles=handles, fontsize=8, loc="lower left")
    else:
        ax.legend(fontsize=8, loc="lower left")
    ax.set_xlabel("terrain roughness sigma [m]")
    ax.set_ylabel("MFPT [steps]")
    ax.set_title("Fig. 5.6: MFPT vs roughness (robustness VI, PD controller, 9 step sizes)"
                 + (" [quick]" if cfg["quick"] else ""), fontsize=9)
    # the thesis's statement as a caption below the axes (not on top of its own line)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    fig.text(0.01, 0.01, THESIS_STATEMENT, fontsize=7, va="bottom", ha="left")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _async_curve(path, ac: dict, table, cost, gamma: float, tol: float, quick: bool) -> dict:
    """The asynchronous learning curve against synchronous VI at ``ac["sigma"]`` (figure at
    ``path``); the record's ``async`` entry."""
    import jax
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    p_async = terrain.gaussian(float(ac["sigma"]))
    sync = value_iteration(table, p_async, cost, gamma=gamma, tol=tol)
    sync_m = mfpt(table, p_async, sync.policy)
    t0 = time.perf_counter()
    a = async_value_iteration(jax.random.PRNGKey(int(ac["seed"])), table, p_async, cost,
                              int(ac["n_steps"]), gamma=gamma,
                              record_every=int(ac["record_every"]), record_policies=True)
    curve_mfpt = np.array([float(mfpt(table, p_async, pp).mfpt)
                           for pp in np.asarray(a.curve_policy)])
    async_s = time.perf_counter() - t0
    # the thesis's stopping rule: three successive MFPT evaluations within 5 %
    i_stop = stable_window_end(curve_mfpt)
    thesis_stop = int(np.asarray(a.curve_steps)[i_stop]) if i_stop >= 0 else None
    steps = np.asarray(a.curve_steps)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7.5, 6), sharex=True)
    cm = np.where(np.isfinite(curve_mfpt), curve_mfpt, np.nan)
    ax1.semilogy(steps, cm, ".-", label="asynchronous on-trajectory VI (greedy policy)")
    if np.isfinite(float(sync_m.mfpt)):
        ax1.axhline(float(sync_m.mfpt), color="C1", label="synchronous VI")
    ax1.set_ylabel("MFPT [steps]")
    ax1.set_title(f"Learning curve at sigma = {ac['sigma']} m"
                  + (" [quick]" if quick else ""))
    ax1.legend(fontsize=8)
    res_ = np.asarray(a.curve_residual, float)
    pos = res_[np.isfinite(res_) & (res_ > 0)]
    if pos.size and pos.max() / pos.min() > 10:  # spans decades: log axis
        ax2.semilogy(steps, res_, ".-")
    else:  # a narrow band (e.g. 9.90-9.94): a linear axis with plain tick labels
        from matplotlib.ticker import ScalarFormatter

        ax2.plot(steps, res_, ".-")
        fmt = ScalarFormatter(useOffset=False)
        fmt.set_scientific(False)
        ax2.yaxis.set_major_formatter(fmt)
    ax2.set_xlabel("learning steps")
    ax2.set_ylabel("Bellman residual max|TV - V|")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return {"sigma": float(ac["sigma"]), "steps": steps, "mfpt": curve_mfpt,
            "falls": np.asarray(a.curve_falls),
            "bellman_residual": np.asarray(a.curve_residual),
            "sync_mfpt": float(sync_m.mfpt), "sync_iterations": int(sync.iterations),
            "thesis_rule_converged_at_step": thesis_stop,
            "seconds": async_s}


def _walk_check(wc: dict, table, sigmas, pol) -> dict:
    """Monte Carlo walk check at the roughest sigma, walkers started from the QSD."""
    import jax
    import numpy as np

    p_w = terrain.gaussian(float(sigmas[-1]))
    mw = mfpt(table, p_w, pol[-1])
    walk_summary = {"sigma": float(sigmas[-1]), "mfpt": float(mw.mfpt)}
    if np.isfinite(float(mw.mfpt)):
        rng = np.random.default_rng(int(wc["seed"]))
        starts = rng.choice(table.n_states, size=int(wc["n_walkers"]), p=np.asarray(mw.qsd))
        t0 = time.perf_counter()
        w = walk(jax.random.PRNGKey(int(wc["seed"])), table, p_w, pol[-1], starts,
                 int(wc["n_walkers"]), int(wc["max_steps"]))
        st, fell = np.asarray(w.steps), np.asarray(w.fell)
        walk_summary.update(
            n_walkers=int(st.size), max_steps=int(wc["max_steps"]),
            censored=int((~fell).sum()), mean_steps_fallen_only=float(st[fell].mean())
            if fell.any() else None, mean_steps_censored_lower_bound=float(st.mean()),
            mean_distance_m=float(np.asarray(w.distance).mean()),
            # from the QSD the time to fall is geometric: censored MLE = total steps / falls
            mfpt_monte_carlo_censored_mle=float(st.sum() / fell.sum()) if fell.any() else None,
            seconds=time.perf_counter() - t0)
        print(f"walk check: {walk_summary}")
    return walk_summary


def report_rows(s: dict) -> list[dict]:
    """The reported numbers of this experiment's ``summary.json`` (rows of
    :mod:`compassgait.rows`, for ``summary.md`` and ``record.json``)."""
    rows = Rows("ch5_robustness")
    row = rows.row
    sig = s.get("sigmas_m") or []
    mf = s.get("mfpt_steps") or []
    near = None
    if sig and mf:
        i = min(range(len(sig)), key=lambda j: abs(sig[j] - 0.01))
        near = (sig[i], mf[i])
    row("MFPT near sigma = 0.01 m [steps]", near[1] if near else None, thesis=1e3,
        thesis_text="~1e3 (statement, Fig. 5.6)",
        note=(f"at sigma {near[0]:.4g} m; " if near else "")
        + "QSD MFPT of the robustness policy", explained_in=("results_ch5", "fidelity_ch5"))
    row("MFPT at the roughest sigma [steps]", mf[-1] if mf else None,
        note="Fig. 5.6 not tabulated")
    ts = s.get("thesis_stop") or {}
    ts_mf = ts.get("mfpt_steps") or []
    if near and len(ts_mf) == len(sig):
        i = sig.index(near[0])
        row("MFPT near sigma = 0.01 m, learnt under the thesis's stop rule [steps]",
            ts_mf[i], thesis=1e3, thesis_text="~1e3 (statement, Fig. 5.6)",
            note=f"asynchronous VI, MFPT every {fmt_value(ts.get('check_every'))} steps, "
                 f"stopped at step {fmt_value((ts.get('stop_step') or [None] * len(sig))[i])} "
                 "(3 checks within 5 %)", explained_in=("results_ch5",))
    row("Monte Carlo MFPT (chain walk) [steps]",
        get_path(s, "walk.mfpt_monte_carlo_censored_mle"),
        note=f"vs QSD MFPT {fmt_value(inf_text(get_path(s, 'walk.mfpt')))}")
    return rows.rows


__all__ = [
    "CONFIG", "QUICK", "THESIS_STATEMENT", "TINY", "main", "report_rows",
]


if __name__ == "__main__":
    main()
