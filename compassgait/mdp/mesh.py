"""A policy's chain on a mesh of the states it reaches (Saglam & Byl's meshing, 2014).

The tensor-grid chains (:mod:`compassgait.mdp.interpolation`,
:mod:`compassgait.mdp.successor_chain`) replace each continuous successor x' by grid vertices
around it. Simplex weights keep the mean (E[vertex] = x') but add variance at every step, of
the order of the cell width squared; the chain's stationary spread is wider than the walker's,
and a rare end (a grid exit 4 standard deviations out) becomes several times likelier. That
spread is numerical diffusion, and refining one axis of a tensor grid does not remove it.

The mesh chain does not interpolate. Its states are continuous states the walker reaches:

1. the mesh starts as {x0};
2. every new mesh point p takes the closed loop's action a(p) (the greedy action of Q
   interpolated at p under ``rule``,
   :func:`~compassgait.mdp.interpolation.interpolated_policy_lookup`) and its step is
   simulated at every height: x'_k = step(p, a(p), h_k);
3. a successor that falls, or leaves the grid (where the closed loop with the strict rule
   stops), ends the walk; every other successor of positive probability that lies farther than
   ``radius`` from every mesh point becomes a mesh point (Saglam & Byl's rule; within one round
   the candidates are added greedily in order, each suppressing those within ``radius``);
4. repeat until a round adds nothing.

With ``match_action`` (the default) a successor snaps only to points that take the action the
closed loop takes at the successor itself, and becomes a point when none of them lies within
``radius``. The chain's actions are then the walker's: no snap crosses a switching surface of
the policy, which plain nearest snapping does on a share of steps of the order of the radius.

Distances are Euclidean in scaled coordinates x / scale (default: each axis's median grid
spacing, so ``radius`` is in grid cells). The chain moves from p to the mesh point nearest to
x'_k with probability p_k; the snap is at most ``radius`` by construction, and it is a fixed
displacement, not a random spread. It has a failure of its own: a drift slower than ``radius``
per step is snapped back onto the points it came from, so a radius comparable to the walker's
per-step motion erases its transient or its slow escape (:func:`mesh_snap_ratio` measures it).
Use a decreasing sequence of radii and read the MFPT where it has stopped changing.
The mesh covers the policy's reachable set only, so its size follows that set, not the grid's
volume (for the tradeoff policy of the 41,616-state walk-fitted grid, with matched actions:
2,142 points at a quarter cell, 9,889 at an eighth).

What it is for: the MFPT (quasi-stationary distribution,
:func:`compassgait.mdp.mfpt.mfpt_matrices`), per-side end rates and walks of one policy,
without Monte Carlo and without the tensor chain's diffusion. The policy itself comes from
value iteration on a grid (any rule); the mesh only evaluates it.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from compassgait.mdp.build import simulate_chunk
from compassgait.mdp.chain import (
    END_OFF_GRID,
    PolicyChain,
    chain_matrices,
    end_mass,
    make_chain,
    side_bits,
)
from compassgait.mdp.grid import FALL_STATE, Grid
from compassgait.mdp.interpolation import check_rule, interpolated_policy_lookup
from compassgait.mdp.mfpt import chain_mfpt
from compassgait.mdp.walk import check_walk_args, walk_chain

MESH_BLOCK = 8192
"""Mesh points simulated per compiled block (x K heights each; one compile, bounded memory)."""
DEFAULT_MAX_POINTS = 200_000
"""Default size limit of a mesh (a mesh larger than this is refused, not truncated)."""
END_INDEX = FALL_STATE
"""Index of the absorbing end state (fall, or successor off the grid) in a mesh chain."""


class PolicyMesh(eqx.Module):
    """A chain on M mesh points; row 0 is the absorbing end state.

    points [M + 1, D] (row 0 zeros); index [M + 1, K] int32 (the mesh point each successor
    snaps to; END_INDEX where it ends); snap [M + 1, K] (scaled distance from the successor to
    that point: <= radius at every height of positive probability, unbounded at the others,
    which the chain never takes; 0 where it ends); end [M + 1, K] bool; extra: dict of [M + 1, ...]
    per-point arrays from the successor function (row 0 zeros); scale [D]; radius (scaled).
    Point 1 is the start state.
    """

    points: np.ndarray
    index: np.ndarray
    snap: np.ndarray
    end: np.ndarray
    extra: dict
    scale: np.ndarray
    radius: float = eqx.field(static=True)

    @property
    def n_points(self) -> int:
        return int(np.shape(self.points)[0]) - 1


Mesh = PolicyMesh
"""Deprecated alias of :class:`PolicyMesh` (the name clashes with ``jax.sharding.Mesh``)."""


def _greedy_cover(cands: np.ndarray, radius: float) -> np.ndarray:
    """Candidates [C, D] (scaled) -> indices of those kept by the greedy rule: in order, keep
    a candidate unless an earlier kept one lies within ``radius``."""
    from scipy.spatial import cKDTree

    tree = cKDTree(cands)
    keep = np.zeros(len(cands), bool)
    dead = np.zeros(len(cands), bool)
    for i in range(len(cands)):
        if dead[i]:
            continue
        keep[i] = True
        dead[tree.query_ball_point(cands[i], radius)] = True
    return np.flatnonzero(keep)


def _nearest(pts, pt_labels, x, x_labels):
    """(distance [N], index [N]) of the nearest point to each x [N, D] (scaled), among the
    points of its own label when labels are given (distance inf where a label has none)."""
    from scipy.spatial import cKDTree

    dist = np.full(x.shape[0], np.inf)
    j = np.zeros(x.shape[0], np.int64)
    if x.shape[0] == 0:
        return dist, j
    if x_labels is None:
        dist, j = cKDTree(pts).query(x)
        return dist, j.astype(np.int64)
    for lab in np.unique(x_labels):
        sel = x_labels == lab
        own = np.flatnonzero(pt_labels == lab)
        if own.size:
            dd, jj = cKDTree(pts[own]).query(x[sel])
            dist[sel], j[sel] = dd, own[jj]
    return dist, j


def build_mesh(successor_fn: Callable[[np.ndarray], dict], x0, probs, *, radius: float,
               scale=None, max_points: int = DEFAULT_MAX_POINTS, progress: bool = False,
               label: str = "mesh") -> PolicyMesh:
    """Mesh the reachable set of a closed-loop map (module docstring, steps 1-4).

    successor_fn: points [B, D] -> dict with ``end`` [B, K] bool (the successor ends the
    walk), ``next_state`` [B, K, D] and any other [B, ...] arrays (kept in ``PolicyMesh.extra``);
    x0 [D]: the start state; probs [K] (successors of zero probability are never meshed);
    radius > 0 in scaled units; scale [D] > 0 (default ones).

    Labels (e.g. the action taken): when successor_fn also returns ``label`` [B] (int, each
    point's) and ``next_label`` [B, K] (the label the map would give each successor), a
    successor snaps only to points of its own label, and becomes a point when none lies
    within ``radius``. The chain then takes the labels the map takes: no snap crosses a
    switching surface of the labels. (A successor identical to a point of another label,
    which only a map that labels one state two ways can make, snaps to that point.)
    """
    x0 = np.asarray(x0, np.float64)
    if x0.ndim != 1 or not np.all(np.isfinite(x0)):
        raise ValueError(f"x0: expected a finite state vector [D], got {x0!r}")
    d = x0.shape[0]
    scale = np.ones(d) if scale is None else np.asarray(scale, np.float64)
    if scale.shape != (d,) or not np.all(np.isfinite(scale) & (scale > 0)):
        raise ValueError(f"scale: expected [{d}] finite values > 0, got {scale!r}")
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius={radius!r}: must be finite and > 0 (scaled units)")
    if not (isinstance(max_points, int | np.integer) and max_points >= 1):
        raise ValueError(f"max_points={max_points!r}: must be an integer >= 1")
    probs = np.asarray(probs, np.float64)
    if probs.ndim != 1 or probs.size == 0 or np.any(probs < 0) or not np.all(np.isfinite(probs)):
        raise ValueError(f"probs: expected [K] finite probabilities >= 0, got shape "
                         f"{probs.shape}")
    live = probs > 0
    t0 = time.perf_counter()
    raw = x0[None]  # the points as the map gave them (unscaled, exact)
    pts = raw / scale
    labels = np.zeros(0, np.int64)
    new = raw
    outs: list[dict] = []
    rounds = 0
    labelled = None
    while new.shape[0]:
        o = {k: np.asarray(v) for k, v in successor_fn(new).items()}
        end = o["end"].astype(bool)
        xn = o["next_state"].astype(np.float64)
        if end.shape != (new.shape[0], probs.size) or xn.shape != (*end.shape, d):
            raise ValueError(f"successor_fn: expected end [{new.shape[0]}, {probs.size}] and "
                             f"next_state [{new.shape[0]}, {probs.size}, {d}], got "
                             f"{end.shape} and {xn.shape}")
        if labelled is None:
            labelled = "next_label" in o
        if labelled:
            if o["label"].shape != (new.shape[0],) or o["next_label"].shape != end.shape:
                raise ValueError(f"successor_fn: expected label [{new.shape[0]}] and "
                                 f"next_label {list(end.shape)}, got {o['label'].shape} and "
                                 f"{o['next_label'].shape}")
            labels = np.concatenate([labels, o["label"].astype(np.int64)])
        outs.append(o)
        mask = ~end & live[None]
        c_raw = xn[mask]
        c = c_raw / scale
        c_lab = o["next_label"][mask].astype(np.int64) if labelled else None
        dist, _ = _nearest(pts, labels, c, c_lab)
        far = dist > radius
        if labelled and far.any():  # never a second copy of an existing point
            far[far] = _nearest(pts, None, c[far], None)[0] > 0
        c_raw, c = c_raw[far], c[far]
        keep = []
        if c.shape[0]:
            groups = [np.arange(c.shape[0])] if not labelled else [
                np.flatnonzero(c_lab[far] == lab) for lab in np.unique(c_lab[far])]
            for g in groups:
                keep.append(g[_greedy_cover(c[g], radius)])
        keep = np.sort(np.concatenate(keep)) if keep else np.zeros(0, np.int64)
        new = c_raw[keep]
        raw = np.concatenate([raw, new])
        pts = np.concatenate([pts, c[keep]])
        rounds += 1
        if progress:
            print(f"[{label}] round {rounds}: {pts.shape[0]} points (+{new.shape[0]}), "
                  f"{time.perf_counter() - t0:.0f} s", flush=True)
        if pts.shape[0] > max_points:
            raise RuntimeError(f"{label}: more than max_points={max_points} mesh points after "
                               f"{rounds} rounds (radius {radius}); use a larger radius or "
                               f"raise max_points")
    cat = {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}
    m = pts.shape[0]
    end = cat.pop("end").astype(bool)
    xs = (cat["next_state"] / scale).reshape(-1, d)
    xl = cat["next_label"].reshape(-1).astype(np.int64) if labelled else None
    dist, j = _nearest(pts, labels, xs, xl)
    if labelled:  # no point of its label within the radius (a height of zero probability,
        # never meshed, or the identical-point case above): the nearest point of any label
        bad = dist > radius
        dist[bad], j[bad] = _nearest(pts, None, xs[bad], None)
    j = j.reshape(m, -1) + 1
    dist = dist.reshape(m, -1)
    index = np.where(end, END_INDEX, j).astype(np.int32)
    snap = np.where(end, 0.0, dist)

    def pad(a):
        return np.concatenate([np.zeros((1, *a.shape[1:]), a.dtype), a])

    return PolicyMesh(points=pad(raw), index=pad(index), snap=pad(snap),
                end=np.concatenate([np.ones((1, probs.size), bool), end]),
                extra={k: pad(v) for k, v in cat.items()}, scale=scale, radius=float(radius))


def as_policy_chain(mesh: PolicyMesh, probs, *, grid: Grid | None = None,
                    rule: str = "simplex") -> PolicyChain:
    """The mesh chain as a :class:`~compassgait.mdp.chain.PolicyChain` over its points
    (kind ``mesh``, V = 1, start: point 1). With ``grid`` and a :func:`policy_mesh` (its
    ``extra`` holds next_state, fallen, distance, duration, energy) the ends are labelled by
    side (the box of ``rule``); otherwise every non-fall end is
    :data:`~compassgait.mdp.chain.END_OFF_GRID` and the step outcomes are 0."""
    p = np.asarray(probs, np.float64)
    idx = np.asarray(mesh.index)[1:].astype(np.int64)
    end = np.asarray(mesh.end)[1:]
    m, k = idx.shape
    if p.shape != (k,):
        raise ValueError(f"probs: expected [K] = [{k}] like the mesh, got {p.shape}")
    ex = mesh.extra
    if grid is not None and "next_state" in ex and "fallen" in ex:
        bits = side_bits(grid, np.asarray(ex["next_state"])[1:], np.asarray(ex["fallen"])[1:],
                         closed=rule != "nearest")
        bits = np.where(bits == 0, END_OFF_GRID, bits)
    else:
        bits = np.full(end.shape, END_OFF_GRID, np.int32)
    zero = np.zeros((m, k))
    outcome = [np.asarray(ex[n])[1:] if n in ex else zero
               for n in ("distance", "duration", "energy")]
    return make_chain(np.where(end, FALL_STATE, idx)[..., None], np.ones((m, k, 1)), *outcome,
                      np.where(end, bits, 0), p, [1], [1.0], kind="mesh",
                      end_prob=(end * p[None]).sum(axis=1))


def mesh_matrices(mesh: PolicyMesh, probs):
    """(Q [M, M] CSR without the end state, f [M] one-step end probabilities) (NumPy/SciPy):
    :func:`compassgait.mdp.chain.chain_matrices` of :func:`as_policy_chain`."""
    return chain_matrices(as_policy_chain(mesh, probs))


def mesh_mfpt(mesh: PolicyMesh, probs) -> dict:
    """MFPT of the mesh chain as a dict (mfpt from the quasi-stationary distribution;
    per_state [M + 1], qsd [M + 1], ..., ``mfpt_from_start``: from point 1, the start state):
    :func:`compassgait.mdp.mfpt.chain_mfpt` of :func:`as_policy_chain`."""
    m = chain_mfpt(as_policy_chain(mesh, probs))
    return {"mfpt": m.mfpt, "lambda2": m.lambda2, "one_minus_lambda2": m.one_minus_lambda2,
            "per_state": m.per_state, "qsd": m.qsd, "iterations": m.iterations,
            "mfpt_from_start": m.mfpt_from_start}


# --- the walker's mesh --------------------------------------------------------------------


def grid_scale(grid: Grid) -> np.ndarray:
    """Each axis's median spacing [4] (1 on an axis with one value): ``radius`` in grid cells."""
    out = []
    for ax in grid.axes:
        dif = np.diff(np.asarray(ax, np.float64))
        out.append(float(np.median(dif)) if dif.size else 1.0)
    return np.asarray(out)


@functools.partial(jax.jit, static_argnames=("rule", "devices"))
def _policy_block(params, heights, actions, grid, q, states, rule, devices):
    """[B, 4] -> the closed loop's action [B] and on-grid flag [B] at each state, and its step's
    outcomes [B, K] (next_state [B, K, 4]) with on_grid [B, K] and the closed loop's next
    action next_action [B, K] (0 off the grid) at each successor."""
    def look(x):
        return interpolated_policy_lookup(grid, q, x, rule)[:2]

    a, on = jax.vmap(look)(states)
    out = simulate_chunk(params, heights, actions, states, a, devices=devices)
    a_next, on_next = jax.vmap(jax.vmap(look))(out["next_state"])
    out["on_grid"] = on_next
    out["next_action"] = a_next
    return a, on, out


def policy_mesh(params, grid: Grid, actions, q, x0, probs, heights, *, radius: float = 0.25,
                rule: str = "simplex", scale=None, max_points: int = DEFAULT_MAX_POINTS,
                match_action: bool = True, block: int = MESH_BLOCK, devices=None,
                progress: bool = False) -> PolicyMesh:
    """The mesh chain (module docstring) of the closed loop that acts greedily on ``q``.

    grid: the policy's grid; q [S, A] (costs, minimised, e.g. ``VIResult.q``) looked up with
    ``rule`` exactly as :func:`compassgait.closed_loop.closed_loop_walks` does; x0 [4] (SI) on
    the grid; probs [K] over ``heights`` [K] (m); radius in units of ``scale`` (default
    :func:`grid_scale`: grid cells). A successor ends the walk when it falls or leaves the grid
    (the closed loop's strict rule). ``PolicyMesh.extra`` holds action [M + 1] and the steps'
    next_state [M + 1, K, 4], distance [m], duration [s], energy [J] and fallen [M + 1, K].
    ``match_action`` (default): a successor snaps only to points that take the action the
    closed loop takes at the successor itself (``build_mesh``'s labels), so the chain's
    action sequence is the walker's; otherwise to the nearest point of any action.
    ``block``: points simulated per compiled call (a fixed shape: one compile).
    """
    check_rule(rule)
    q = np.asarray(q)
    n_act = int(np.shape(actions.alpha_des)[0])
    if q.shape != (grid.n_states, n_act):
        raise ValueError(f"q: expected [S, A] = [{grid.n_states}, {n_act}], got {q.shape}")
    h = np.asarray(heights, np.float64)
    p = np.asarray(probs, np.float64)
    if h.ndim != 1 or h.size == 0 or p.shape != h.shape:
        raise ValueError(f"probs: expected [K] = [{h.size}] like heights, got {p.shape}")
    if not (isinstance(block, int | np.integer) and block >= 1):
        raise ValueError(f"block={block!r}: must be an integer >= 1")
    x0 = np.asarray(x0, np.float64)
    if x0.shape != (4,):
        raise ValueError(f"x0: expected [4] (SI), got shape {x0.shape}")
    qj = jnp.asarray(q)
    if not bool(interpolated_policy_lookup(grid, qj, jnp.asarray(x0), rule)[1]):
        raise ValueError(f"x0={x0.tolist()}: outside the grid (the closed loop has no policy "
                         f"there)")
    scale = grid_scale(grid) if scale is None else scale
    devices = tuple(jax.devices() if devices is None else devices)
    h_dev = jnp.asarray(h)

    def successors(xs):
        n = xs.shape[0]
        blk = -(-int(block) // len(devices)) * len(devices)  # one shape: one compile
        parts = []
        for lo in range(0, n, blk):
            hi = min(lo + blk, n)
            xb = np.repeat(xs[lo:lo + 1], blk, axis=0)  # padding: a real state, dropped
            xb[: hi - lo] = xs[lo:hi]
            a, _, out = _policy_block(params, h_dev, actions, grid, qj, jnp.asarray(xb), rule,
                                      devices)
            parts.append({"action": np.asarray(a)[: hi - lo],
                          **{k: np.asarray(out[k])[: hi - lo] for k in
                             ("next_state", "distance", "duration", "energy", "fallen",
                              "on_grid", "next_action")}})
        o = {k: np.concatenate([pt[k] for pt in parts]) for k in parts[0]}
        o["end"] = o["fallen"] | ~o.pop("on_grid")
        if match_action:
            o["label"], o["next_label"] = o["action"], o["next_action"]
        return o

    return build_mesh(successors, x0, p, radius=radius, scale=scale, max_points=max_points,
                      progress=progress, label=f"mesh r={radius:g}")


def mesh_exit_mass(grid: Grid, mesh: PolicyMesh, probs, weights, *,
                   rule: str = "simplex") -> dict:
    """Where the mesh chain ends its walks, per step under ``weights`` [M + 1] (e.g. the QSD;
    normalised): {"fall": ..., "x1_below": ..., ..., "x4_above": ...}, the sides of
    :func:`compassgait.mdp.grid.box_sides` for ``rule`` (the closed loop's lookup). Needs a
    :func:`policy_mesh`. :func:`compassgait.mdp.chain.end_mass` of :func:`as_policy_chain`."""
    out = end_mass(as_policy_chain(mesh, probs, grid=grid, rule=rule), weights)
    return {k: out[k] for k in ("fall", "x1_below", "x1_above", "x2_below", "x2_above",
                                "x3_below", "x3_above", "x4_below", "x4_above")}


def mesh_snap_ratio(mesh: PolicyMesh, probs, weights) -> float:
    """How much of each step the snap undoes: E[snap] / E[|x' - p|] (scaled distances, over
    heights with ``probs`` and points with ``weights`` [M + 1], e.g. the QSD; ends left out).

    Near 0 the chain follows the map; where it approaches 1 the snap is as large as the move
    itself, and a drift slower than ``radius`` per step is erased (the walker's transient, or
    its slow escape, is snapped back onto the points it came from). Then the mesh's MFPT
    is not to be trusted; halve the radius until it stops changing.
    """
    p = np.asarray(probs, np.float64)
    wt = np.asarray(weights, np.float64)[1:]
    live = ~np.asarray(mesh.end)[1:]
    pts = np.asarray(mesh.points)[1:] / mesh.scale
    xn = np.asarray(mesh.extra["next_state"])[1:] / mesh.scale
    move = np.linalg.norm(xn - pts[:, None, :], axis=-1)
    mass = wt[:, None] * p[None, :] * live
    den = float(np.sum(mass * move))
    return float(np.sum(mass * np.asarray(mesh.snap)[1:]) / den) if den > 0 else float("nan")


def mesh_summary(grid: Grid, mesh: PolicyMesh, probs, *, rule: str = "simplex") -> dict:
    """A :func:`policy_mesh` chain in numbers: points, mfpt_qsd, mfpt_from_start, snap_max
    (largest snap at heights of positive probability), snap_over_move_qsd
    (:func:`mesh_snap_ratio` under the QSD) and end_mass_per_step_qsd
    (:func:`mesh_exit_mass`); the last two nan / None where the QSD is empty (MFPT = inf)."""
    p = np.asarray(probs, np.float64)
    m = mesh_mfpt(mesh, p)
    qsd = np.asarray(m["qsd"])
    has_qsd = qsd.sum() > 0
    return {"points": mesh.n_points, "mfpt_qsd": float(m["mfpt"]),
            "mfpt_from_start": float(m["mfpt_from_start"]),
            "snap_max": float(np.max(np.asarray(mesh.snap)[:, p > 0])),
            "snap_over_move_qsd": mesh_snap_ratio(mesh, p, qsd) if has_qsd else float("nan"),
            "end_mass_per_step_qsd": (mesh_exit_mass(grid, mesh, p, qsd, rule=rule)
                                      if has_qsd else None)}


def mesh_walks(key, mesh: PolicyMesh, probs, n_walkers: int, *, target_m: float = 1000.0,
               max_steps: int = 10_000):
    """``n_walkers`` walks on a :func:`policy_mesh` chain from its start point (heights drawn
    with ``fold_in(key_w, t)`` as on every chain). Returns WalkStats [W]; a walk that ends
    (fall, or off the grid) counts as ``fell``, as on the tensor chains
    (:func:`compassgait.mdp.walk.walk_chain` of :func:`as_policy_chain`)."""
    check_walk_args(n_walkers, max_steps, target_m)
    return walk_chain(key, as_policy_chain(mesh, probs), n_walkers, target_m=target_m,
                      max_steps=max_steps)


__all__ = ["DEFAULT_MAX_POINTS", "END_INDEX", "MESH_BLOCK", "Mesh", "PolicyMesh",
           "as_policy_chain", "build_mesh", "grid_scale", "mesh_exit_mass", "mesh_matrices",
           "mesh_mfpt", "mesh_snap_ratio", "mesh_summary", "mesh_walks", "policy_mesh"]
