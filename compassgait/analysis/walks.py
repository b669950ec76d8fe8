"""Summaries of walks (chain or closed loop), Monte Carlo MFPT from walks and the thesis's
operating-point clustering (chapter 6).

All SCTs go through :func:`compassgait.analysis.metrics.sct_mass_kg` (the one normalisation).
"""

from __future__ import annotations

import numpy as np

from compassgait.analysis.metrics import sct_mass_kg
from compassgait.mdp.grid import AXIS_NAMES
from compassgait.mdp.walk import KM_M, WalkStats
from compassgait.model.params import ModelParams

POINT_TOL = (0.05, 0.05)
"""The thesis's lumping tolerance for operating points: (speed m/s, SCT)."""


def mfpt_from_walks(steps_taken, fell) -> dict:
    """Monte Carlo MFPT estimates from walks [W] that may be censored (still standing).

    ``steps_taken`` counts the falling step. ``censored_mle`` = total steps / falls: the MLE
    of the mean of a geometric time to fall from censored walks (inf when nothing fell; valid
    when the per-step fall chance is roughly constant along the walk, as from the
    quasi-stationary distribution). ``fallen_mean`` (None if nothing fell) is unbiased only
    when nothing was censored; ``censored_lower_bound`` is the mean over all walkers.
    """
    st = np.asarray(steps_taken, np.float64).ravel()
    f = np.asarray(fell, bool).ravel()
    n_fell = int(f.sum())
    return {
        "falls": n_fell, "censored": int((~f).sum()),
        "censored_mle": float(st.sum() / n_fell) if n_fell > 0 else float("inf"),
        "fallen_mean": float(st[f].mean()) if n_fell > 0 else None,
        "censored_lower_bound": float(st.mean()),
    }


def walk_summary(stats: WalkStats, params: ModelParams | None = None,
                 target_m: float = KM_M) -> dict:
    """Reduce walks [W] to the chapter-6 numbers (plain floats).

    speed = total distance / total time [m/s]; sct_total_mass = E / (M g D) with M the total
    mass, sct_thesis_3g = E / (3 g D); mean_steps per walker; falls_per_km = terminations
    (falls + leaving the grid) per km walked; energy_per_step_j; completed fraction;
    mfpt_censored_mle = (steps + terminations) / terminations — the geometric-time MLE of the
    mean steps to a fall from censored walks (inf when nothing fell; valid only when the
    per-step fall chance is roughly constant along the walk).
    """
    params = ModelParams() if params is None else params
    d = np.asarray(stats.distance, np.float64).ravel()
    e = np.asarray(stats.energy, np.float64).ravel()
    t = np.asarray(stats.duration, np.float64).ravel()
    n = np.asarray(stats.steps).ravel()
    fell = np.asarray(stats.fell).ravel()
    left = np.asarray(stats.left_grid).ravel()
    done = np.asarray(stats.done).ravel()
    g = float(params.gravity)
    m_total = float(sct_mass_kg(params, "total_mass"))
    m_3g = float(sct_mass_kg(params, "thesis_3g"))
    dsum, esum, tsum, nsum = d.sum(), e.sum(), t.sum(), n.sum()
    term = int(fell.sum() + left.sum())
    per_walker_speed = np.where(t > 0, d / np.where(t > 0, t, 1), np.nan)
    per_walker_sct = np.where(d > 0, e / (m_total * g * np.where(d > 0, d, 1)),
                              np.nan)
    return {
        "n_walkers": int(d.size), "target_m": float(target_m),
        "completed_fraction": float(done.mean()),
        "falls": int(fell.sum()), "left_grid": int(left.sum()),
        "distance_total_m": float(dsum), "mean_distance_m": float(d.mean()),
        "speed_mps": float(dsum / tsum) if tsum > 0 else 0.0,
        "speed_mps_walker_mean": float(np.nanmean(per_walker_speed))
        if np.any(np.isfinite(per_walker_speed)) else 0.0,
        "sct_total_mass": float(esum / (m_total * g * dsum))
        if dsum > 0 else float("inf"),
        "sct_thesis_3g": float(esum / (m_3g * g * dsum)) if dsum > 0
        else float("inf"),
        "sct_total_mass_walker_mean": float(np.nanmean(per_walker_sct))
        if np.any(np.isfinite(per_walker_sct)) else float("inf"),
        "mean_steps": float(n.mean()),
        "step_length_m": float(dsum / nsum) if nsum > 0 else 0.0,
        "falls_per_km": float(term / (dsum / KM_M)) if dsum > 0 else float("inf"),
        "energy_per_step_j": float(esum / nsum) if nsum > 0 else 0.0,
        "mfpt_censored_mle": mfpt_from_walks(n + fell + left, fell | left)["censored_mle"],
    }


def operating_points(speed, sct, tol=POINT_TOL) -> tuple[np.ndarray, np.ndarray]:
    """Lump (speed, SCT) points the thesis's way: complete-linkage clusters in which every
    pair differs by at most 2 tol per coordinate (so each member lies within ~tol of the
    cluster mean). Returns (labels [B] in 0..C-1, centres [C, 2]). Non-finite points get -1.
    """
    from scipy.cluster.hierarchy import fcluster, linkage

    pts = np.stack([np.asarray(speed, float), np.asarray(sct, float)], axis=1)
    ok = np.all(np.isfinite(pts), axis=1)
    labels = np.full(pts.shape[0], -1)
    if ok.sum() == 0:
        return labels, np.zeros((0, 2))
    if ok.sum() == 1:
        labels[ok] = 0
        return labels, pts[ok]
    scaled = pts[ok] / np.asarray(tol, float)
    lab = fcluster(linkage(scaled, method="complete", metric="chebyshev"), t=2.0,
                   criterion="distance") - 1
    labels[ok] = lab
    centres = np.array([pts[ok][lab == c].mean(0) for c in range(lab.max() + 1)])
    return labels, centres


def kmeans_points(speed, sct, k: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """k-means (scipy.cluster.vq.kmeans2, '++' init) of the finite (speed, SCT) points;
    returns (labels [B], -1 for non-finite; centres [k', 2], k' = min(k, #points))."""
    from scipy.cluster.vq import kmeans2

    pts = np.stack([np.asarray(speed, float), np.asarray(sct, float)], axis=1)
    ok = np.all(np.isfinite(pts), axis=1)
    labels = np.full(pts.shape[0], -1)
    kk = int(min(k, ok.sum()))
    if kk < 1:
        return labels, np.zeros((0, 2))
    cent, lab = kmeans2(pts[ok], kk, minit="++", seed=seed)
    labels[ok] = lab
    return labels, cent


# ---------------------------------------------------------------------------------------------
# Where the grid decides the answer: edges of the grid and Table 5.1's box


def _axis_names():

    return AXIS_NAMES


def edge_fractions(grid, counts) -> dict:
    """Fractions of grid-state visits (``counts`` [S]: visits per state index; the fall state
    0 is ignored) at the first ("low") or last ("high") value of each axis.

    Returns {"n": visits counted, "any": fraction on any axis's first or last value,
    "x1".."x4": {"low": .., "high": ..}} (fractions of ``n``; NaN when n = 0).
    """
    c = np.asarray(counts, np.float64).ravel()
    if c.size != grid.n_states:
        raise ValueError(f"counts: expected [S] = [{grid.n_states}], got {c.size}")
    idx = np.unravel_index(np.arange(grid.n_grid), grid.shape)
    w = c[1:]
    n = float(w.sum())
    frac = (lambda m: float(w[m].sum() / n)) if n > 0 else (lambda m: float("nan"))
    out = {"n": int(n)}
    any_edge = np.zeros(grid.n_grid, bool)
    for ax, (name, i) in enumerate(zip(_axis_names(), idx, strict=True)):
        lo, hi = i == 0, i == grid.shape[ax] - 1
        any_edge |= lo | hi
        out[name] = {"low": frac(lo), "high": frac(hi)}
    out["any"] = frac(any_edge)
    return out


def successor_counts(successors, n_states: int) -> np.ndarray:
    """Visits per state [S] of recorded chain successors (any shape; -1 = no step, 0 = fell)."""
    s = np.asarray(successors).ravel()
    return np.bincount(s[s >= 0], minlength=int(n_states)).astype(np.int64)


def _selected_states(x, mask, mask_name: str, per: str) -> np.ndarray:
    """States x [..., 4] flattened to [M, 4], keeping those where ``mask`` (one per state)."""
    xs = np.asarray(x, np.float64).reshape(-1, 4)
    m = np.asarray(mask, bool).ravel()
    if m.size != xs.shape[0]:
        raise ValueError(f"{mask_name}: expected {xs.shape[0]} entries (one per {per}), got "
                         f"{m.size}")
    return xs[m]


def off_box_fractions(grid, x, active) -> dict:
    """Where closed-loop true states x [..., 4] (SI) with ``active`` [...] (the step was taken)
    lie relative to Table 5.1's box, the region that bins to a grid state: per axis,
    "low" = below the axis's first value, "high" = at or above its last value (the binning's
    half-open ``[first, last)``). Also "edge": the fraction whose nearest-edge lookup (each
    coordinate clamped into the box, then binned; the 'nearest' off-grid rule) sits on the
    axis's first / last value.

    Returns {"n": active steps, "any": fraction outside the box, "x1".."x4": {"low", "high",
    "edge_low", "edge_high"}} (fractions of n; NaN when n = 0).
    """
    xs = _selected_states(x, active, "active", "state")
    n = xs.shape[0]
    frac = (lambda m: float(np.mean(m))) if n > 0 else (lambda m: float("nan"))
    out = {"n": int(n)}
    outside = np.zeros(n, bool)
    for ax, (name, a) in enumerate(zip(_axis_names(), grid.axes, strict=True)):
        a = np.asarray(a, np.float64)
        v = xs[:, ax]
        lo, hi = v < a[0], v >= a[-1]
        outside |= lo | hi
        # nearest grid value of the clamped coordinate (midpoint boundaries, upper bin on ties)
        mids = 0.5 * (a[1:] + a[:-1])
        i = np.searchsorted(mids, np.clip(v, a[0], a[-1]), side="right")
        out[name] = {"low": frac(lo), "high": frac(hi), "edge_low": frac(i == 0),
                     "edge_high": frac(i == a.size - 1)}
    out["any"] = frac(outside)
    return out


def exit_side_counts(grid, final_x, left_grid) -> dict:
    """Grid exits of closed-loop walks per axis side: ``final_x`` [W, 4] (SI), each walker's
    last true state (``closed_loop_walks(..., final_x=True)``), ``left_grid`` [W].

    Returns {"x1_below": n, "x1_above": n, ..., "x4_above": n} (counts of the walkers that left
    the grid; "below" = under the axis's first value, "above" = at or over its last, the
    binning's half-open box; an exit outside on two sides counts on both). The keys are
    those of :func:`compassgait.mdp.successor_chain.exit_mass`.
    """
    xs = _selected_states(final_x, left_grid, "left_grid", "walker")
    out = {}
    for d, a in enumerate(grid.axes):
        a = np.asarray(a, np.float64)
        out[f"x{d + 1}_below"] = int(np.sum(xs[:, d] < a[0]))
        out[f"x{d + 1}_above"] = int(np.sum(xs[:, d] >= a[-1]))
    return out


def representative(labels, speed, sct, centres, tol=POINT_TOL) -> list[int]:
    """For each operating point c (``centres`` [C, 2]), the member (label c) nearest its centre
    in tolerance-scaled Chebyshev distance: one triple index per point."""
    lab = np.asarray(labels)
    pts = np.stack([np.asarray(speed, float), np.asarray(sct, float)], axis=1)
    reps = []
    for c, cen in enumerate(np.asarray(centres, float).reshape(-1, 2)):
        members = np.flatnonzero(lab == c)
        d = np.max(np.abs(pts[members] - cen) / np.asarray(tol, float), axis=1)
        reps.append(int(members[np.argmin(d)]))
    return reps


__all__ = ["POINT_TOL", "edge_fractions", "exit_side_counts", "kmeans_points",
           "mfpt_from_walks", "off_box_fractions", "operating_points", "representative",
           "successor_counts", "walk_summary"]
