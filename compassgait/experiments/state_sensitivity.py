"""Beyond the thesis: how sensitive the six heuristic bounds are to the initial state.

The thesis: "it has not been determined how sensitive the heuristic parameters are to changes
in the initial state variables". Here the thesis's 64-probe descent
(:func:`compassgait.optimize.tuner.descend`: all 2^6 sign combinations of the Table 4.2 deltas,
move to the best probe's cropped bounds, stop on a revisit) runs at ``n_states`` Table 5.1 grid
states at once: every iteration is ONE jitted call of states x 64 probes x 10 weights through
the pooled evaluator (:func:`compassgait.batch.pooled_steps`, every local device), built from
the tuner's public pieces (:func:`~compassgait.optimize.tuner.curve_points`,
:func:`~compassgait.optimize.tuner.tradeoff_metric`); each state stops on its own revisit, and
stopped states are no longer stepped. The Table 6.1 state (alpha_des = 27.5 deg, terrain
1 cm; used for every state) is state 0, so its bounds are the "Table-6.1-tuned" bounds.

States: drawn (seeded) from the Table 5.1 grid, keeping those where the Table 4.2 start bounds
give a tradeoff curve with at least ``min_run`` non-failing points (the tuner needs a curve
to start from).

Reported:

* variation of the tuned bounds across states (mean, std, range per bound; correlation with
  X2 and X3);
* loss of the Table-6.1 bounds at each state: P(b_6.1 at s) - P(b_s at s) with P the Eq. 4.4
  metric (lower is better; b_s tuned locally);
* whether a few bound sets, used as actions (at each state the best of the set is chosen),
  recover it: greedy selection from the locally tuned sets of k = 1..``max_sets`` sets
  minimising the mean metric over states, from a states x candidates cross-evaluation matrix
  (one more batched call).

Writes ``state_sensitivity.png``, ``summary.json``, ``config.json``.

    python experiments/state_sensitivity.py [--quick] [--out DIR]
"""

from __future__ import annotations

import time

import numpy as np

from compassgait import thesis
from compassgait.experiments._beyond import parse
from compassgait.io import write_json
from compassgait.mdp.grid import Grid
from compassgait.model.kinematics import check_states
from compassgait.model.params import ModelParams
from compassgait.optimize import tuner

CONFIG = {
    "seed": 0,
    "n_states": 48,
    "candidate_factor": 6,
    "min_run": 5,
    "max_iterations": 50,  # the tuner's own cap (DescentSettings.thesis)
    "max_sets": 4,
    "max_step_time_s": 3.0,
}
QUICK = {"n_states": 12, "max_iterations": 8, "max_step_time_s": 2.0}
TINY = {"n_states": 2, "candidate_factor": 3, "max_iterations": 1, "max_sets": 2,
        "min_run": 1, "max_step_time_s": 1.5}
"""Seconds-long settings on top of QUICK (``--tiny``: tests; numbers meaningless)."""

BOUND_NAMES = ("bI1", "bI2", "bP1", "bP2", "bD1", "bD2")


def _metric_fn(params, alpha_des, terrain, weights):
    """metric(bounds [N, B, 6], states [N, 4], active [N] or None) -> (P [N, B],
    cropped [N, B, 6], run length [N, B]): every state x bound set x weight step in one
    pooled evaluation (:func:`compassgait.optimize.tuner.evaluate_bounds_at_states`); the
    states with ``active`` False are not stepped (their rows are garbage; mask them)."""

    def metric(bounds, states, active=None):
        _, m = tuner.evaluate_bounds_at_states(params, bounds, states, alpha_des, terrain,
                                               weights, active)
        return m.value, m.cropped, m.length

    return metric


def batched_descent(metric, states, start, deltas, max_iterations: int):
    """The thesis's descent at every state (rows of ``states`` [N, 4]) together.

    Returns (bounds [N, 6], metric [N], iterations [N], converged [N]).
    """

    signs = tuner.probe_signs()
    n = states.shape[0]
    cur = np.broadcast_to(np.asarray(start, np.float64), (n, 6)).copy()
    v0, _, _ = metric(cur[:, None, :], states)
    val = np.asarray(v0)[:, 0].copy()
    hist = [[c.copy()] for c in cur]
    done = np.zeros(n, bool)
    iters = np.zeros(n, int)
    for _ in range(max_iterations):
        if done.all():
            break
        probes = np.maximum(cur[:, None, :] + signs[None] * np.asarray(deltas)[None, None], 0.0)
        v, cropped, _ = metric(probes, states, ~done)
        v, cropped = np.asarray(v), np.asarray(cropped)
        best = np.argmin(v, axis=1)
        for s in np.flatnonzero(~done):
            new = cropped[s, best[s]]
            iters[s] += 1
            val[s] = v[s, best[s]]
            revisit = any(np.all(np.abs(new - h) <= tuner.REVISIT_ATOL) for h in hist[s])
            hist[s].append(new.copy())
            cur[s] = new
            done[s] = revisit
    return cur, val, iters, done


def greedy_sets(matrix, max_sets: int) -> list[dict]:
    """Greedy choice of k = 1..max_sets columns of ``matrix`` [N states, C candidates]
    (metric of candidate c at state s, lower better) minimising mean_s min_{c in set}."""
    chosen, out = [], []
    for _ in range(min(max_sets, matrix.shape[1])):
        best, best_val = None, np.inf
        for c in range(matrix.shape[1]):
            if c in chosen:
                continue
            val = matrix[:, chosen + [c]].min(axis=1).mean()
            if val < best_val:
                best, best_val = c, val
        chosen.append(best)
        out.append({"k": len(chosen), "candidates": list(chosen), "mean_metric": float(best_val)})
    return out


def _states(cfg, params, metric, start) -> np.ndarray:
    """The states [N, 4]: Table 6.1's first, then seeded Table 5.1 grid states that are
    physical and that the start bounds walk for at least ``min_run`` steps."""
    pool = Grid.thesis().states()
    rng = np.random.default_rng(cfg["seed"])
    n = int(cfg["n_states"])
    cand = pool[rng.choice(pool.shape[0], size=n * int(cfg["candidate_factor"]),
                           replace=False)]
    physical = []
    for x in cand:
        try:
            check_states(params, x)
            physical.append(x)
        except ValueError:
            pass
    cand = np.asarray(physical)
    _, _, length = metric(np.broadcast_to(start, (cand.shape[0], 1, 6)), cand)
    keep = np.asarray(length)[:, 0] >= int(cfg["min_run"])
    x61 = thesis.state_si(thesis.TABLE_6_1["state"])
    return np.concatenate([x61[None], cand[keep][: n - 1]])


def _figure(path, plt, bounds, states, loss_61, sets, quick: bool) -> None:
    """The tuned bounds per state, the Table 6.1 bounds' loss at each state, and the loss with
    k bound sets as actions."""
    N = states.shape[0]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    units = ["[N·s]" if n.startswith("bI") else "[-]" for n in BOUND_NAMES]
    axes[0].boxplot([bounds[:, i] for i in range(6)],
                    tick_labels=[f"{n} {u}" for n, u in zip(BOUND_NAMES, units, strict=True)])
    axes[0].plot(range(1, 7), bounds[0], "r*", label="Table 6.1 state")
    axes[0].set_ylabel("tuned bound (bI: impulse [N·s]; bP, bD: gain scaling [-])")
    axes[0].set_title(f"Heuristic bounds tuned at {N} states", fontsize=9)
    axes[0].legend()
    sc = axes[1].scatter(thesis.state_thesis_units(states)[:, 2], loss_61,
                         c=states[:, 1], cmap="viridis")
    fig.colorbar(sc, ax=axes[1], label="X2 [m]")
    axes[1].set_xlabel("X3 [deg/s]")
    axes[1].set_ylabel("P(Table 6.1 bounds) - P(local bounds)")
    axes[1].set_title("Loss of the Table-6.1 bounds at each state\n(tuner metric P, lower is "
                      "better)", fontsize=9)
    ks = [0] + [s["k"] for s in sets]
    losses = [float(loss_61.mean())] + [s["mean_loss_vs_local"] for s in sets]
    axes[2].plot(ks, losses, "o-")
    axes[2].set_xticks(ks, ["6.1"] + [str(k) for k in ks[1:]])
    axes[2].set_xlabel("bound sets used as actions (6.1 = Table 6.1 bounds only)")
    axes[2].set_ylabel("mean P(best of the sets) - P(local bounds)")
    axes[2].set_title("A few bound sets as actions", fontsize=9)
    fig.suptitle("Initial-state sensitivity of the Table 6.2 heuristic bounds (64-probe "
                 "descent)" + (" [quick]" if quick else ""), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> dict:
    """Run the experiment (``--tiny``: the TINY settings, for tests)."""
    cfg, out_dir = parse("state_sensitivity", __doc__, CONFIG, QUICK, TINY, argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    params = ModelParams(max_step_time=cfg["max_step_time_s"])
    t61 = thesis.TABLE_6_1
    alpha = t61["alpha_des_deg"] * thesis.DEG
    terrain_m = t61["terrain_m"]
    weights = tuner.curve_weights()
    metric = _metric_fn(params, alpha, terrain_m, weights)
    start = np.asarray(thesis.TABLE_4_2_START_BOUNDS)
    deltas = np.asarray(thesis.TABLE_4_2_DELTAS)

    t0 = time.perf_counter()
    states = _states(cfg, params, metric, start)

    # --- the batched descent
    bounds, val, iters, conv = batched_descent(metric, states, start, deltas,
                                               int(cfg["max_iterations"]))
    t_descent = time.perf_counter() - t0
    # --- cross evaluation: every candidate bound set at every state (one call)
    N = states.shape[0]
    cross, _, _ = metric(np.broadcast_to(bounds[None], (N, N, 6)), states)
    cross = np.asarray(cross)
    local = np.diag(cross)
    loss_61 = cross[:, 0] - local
    sets = greedy_sets(cross, int(cfg["max_sets"]))
    for s in sets:
        s["mean_loss_vs_local"] = float(s["mean_metric"] - local.mean())
    wall = time.perf_counter() - t0

    b_thesis_units = bounds
    var = {name: {"mean": float(b_thesis_units[:, i].mean()),
                  "std": float(b_thesis_units[:, i].std()),
                  "min": float(b_thesis_units[:, i].min()),
                  "max": float(b_thesis_units[:, i].max()),
                  "corr_x2": _corr(states[:, 1], b_thesis_units[:, i]),
                  "corr_x3": _corr(states[:, 2], b_thesis_units[:, i])}
           for i, name in enumerate(BOUND_NAMES)}
    state_rows = [{"state_thesis_units": thesis.state_thesis_units(states[i]).tolist(),
                   "bounds": bounds[i].tolist(), "metric_local": float(local[i]),
                   "metric_table61_bounds": float(cross[i, 0]),
                   "loss_table61": float(loss_61[i]), "iterations": int(iters[i]),
                   "converged": bool(conv[i])} for i in range(N)]

    _figure(out_dir / "state_sensitivity.png", plt, bounds, states, loss_61, sets,
            cfg["quick"])

    summary = {
        "quick": cfg["quick"], "wall_s": wall, "descent_wall_s": t_descent,
        "n_states": int(N), "alpha_des_deg": t61["alpha_des_deg"], "terrain_m": terrain_m,
        "steps_per_descent_iteration": int(N * 64 * weights.size),
        "converged_fraction": float(conv.mean()), "mean_iterations": float(iters.mean()),
        "table61_bounds": bounds[0].tolist(), "thesis_table62_bounds":
            list(thesis.TABLE_6_2_BOUNDS),
        "bound_variation": var,
        "metric_local_mean": float(local.mean()),
        "loss_table61_mean": float(loss_61.mean()),
        "loss_table61_median": float(np.median(loss_61)),
        "loss_table61_max": float(loss_61.max()),
        "fraction_states_table61_no_curve": float(np.mean(cross[:, 0] >= tuner.NO_CURVE_SCT)),
        "loss_table61_mean_where_curve": float(loss_61[cross[:, 0] < tuner.NO_CURVE_SCT].mean()),
        "bound_sets": sets, "states": state_rows,
    }
    write_json(out_dir / "summary.json", summary)
    print(f"[state_sensitivity] {N} states, descent {t_descent:.1f} s; loss of Table-6.1 "
          f"bounds mean {loss_61.mean():.3f}; with k sets: "
          + ", ".join(f"k={s['k']}: {s['mean_loss_vs_local']:.3f}" for s in sets))
    return summary


def _corr(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.std() == 0 or b.std() == 0:
        return None
    return float(np.corrcoef(a, b)[0, 1])


__all__ = ["CONFIG", "QUICK", "TINY", "batched_descent", "greedy_sets", "main"]
