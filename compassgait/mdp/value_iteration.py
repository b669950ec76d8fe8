"""Synchronous value iteration (Eq. 5.1) on the sparse transition operator, batched.

Costs are minimised, with gamma = 0.9 and V(fall) = 0 (digest §5). A cost tensor g [S, A, K]
gives the immediate cost of taking action a in state s when terrain height k occurs; it is 0
whenever the successor is the fall state (the fall state's own row is 0 too, so V(0) = 0).
Each sweep is the Bellman backup

    Q(s, a) = gbar(s, a) + gamma sum_j P(s, a, j) V(j),   V(s) = min_a Q(s, a)

with gbar = sum_k p_k g(s, a, k) computed once per solve and P the merged, fall-folded
:class:`~compassgait.mdp.operator.TransitionOperator` (built once per table, reused for
every sigma and weight triple). :func:`value_iteration` solves B problems in one jitted
call, swept together (values [S, B]: one pass over the operator's indices per sweep for all
B) in one ``lax.while_loop``, each problem frozen at its own convergence: probs [K] or [B, K]
(a roughness sweep), cost [S, A, K] or [B, S, A, K], or Eq. 6.1 weight triples [3] or [B, 3]
(a weight sweep, :func:`solve_weights`), so each problem's result is the one a single solve
gives. The on-trajectory (asynchronous) VI is
:mod:`compassgait.mdp.learning`; :func:`bellman_q` is the dense [S, A, K] backup it uses.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from compassgait import thesis
from compassgait._validate import concrete
from compassgait.mdp.costs import (
    check_tradeoff_weights,
    expected_cost_terms,
)
from compassgait.mdp.operator import TransitionOperator, table_operator
from compassgait.mdp.table import TransitionTable
from compassgait.sharding import AXIS, mesh_1d
from compassgait.terrain import discrete

GAMMA = thesis.GAMMA
"""Discount factor of chapters 5-6."""
DEFAULT_TOL = 1e-10
"""Stop when max_s |V_new(s) - V(s)| < tol (then |V - V*| <= tol gamma / (1 - gamma))."""
DEFAULT_MAX_ITERS = 10_000


class VIResult(eqx.Module):
    """Result of :func:`value_iteration` (a leading [B] axis on every field for a batch).

    values [S]: V (costs, <= 0); policy [S] (int32): greedy action index (argmin Q, lowest
    index on ties); q [S, A]; iterations: backups run; residual: last max |V_new - V|;
    converged: residual < tol.
    """

    values: jnp.ndarray
    policy: jnp.ndarray
    q: jnp.ndarray
    iterations: jnp.ndarray
    residual: jnp.ndarray
    converged: jnp.ndarray


def bellman_q(next_index, cost_bar, probs, values, gamma=GAMMA):
    """Q [S, A] = cost_bar [S, A] + gamma sum_k p_k V[next_index [S, A, K]]."""
    return cost_bar + gamma * jnp.einsum("sak,k->sa", values[next_index], probs)


def check_vi_inputs(table, probs, cost, gamma) -> None:
    """The table's type, probs [K] a distribution over its heights, cost [S, A, K], gamma in
    [0, 1); concrete values only (tracers pass unchecked)."""
    if not isinstance(table, TransitionTable):
        raise ValueError("table: expected a compassgait.mdp.TransitionTable")
    p = concrete(probs)
    if p is not None:

        discrete(p, np.asarray(table.heights))
    shp = np.shape(cost)
    if shp != np.shape(table.next_index):
        raise ValueError(f"cost: expected shape [S, A, K] = {np.shape(table.next_index)}, "
                         f"got {shp}")
    g = concrete(gamma)
    if g is not None and not (0.0 <= float(g) < 1.0):
        raise ValueError(f"gamma={float(g)}: discount factor must lie in [0, 1)")


def _vi_core(op: TransitionOperator, cost_bar, probs, mass, gamma, tol, max_iters, values0):
    """The one synchronous VI core for B problems (traceable).

    cost_bar [B, S, A]; probs [B', K] (B' = B or 1; used when ``mass`` is None, i.e. a
    single-height operator); mass [nnz, B'] or None; values0 [B, S]. The B problems are swept
    together, values laid out [S, B] (:meth:`TransitionOperator.sweep_min` streams the
    operator's indices once per sweep for all of them), in one ``while_loop`` that runs while
    any problem is unconverged. A problem stops at its own convergence (max|dV| < tol) or at
    ``max_iters``: from then on its values, iteration count and residual are frozen, so each
    problem's result is the one its own loop gives.
    """
    n_b = cost_bar.shape[0]
    consts = op.sweep_constants(cost_bar)  # ([R + 1, B], [S, B])
    p_kw = {"probs": probs.T} if mass is None else {"mass": mass}  # [K, B'] / [nnz, B']

    def active(it, res):
        return (it < max_iters) & (res >= tol)

    def cond(c):
        _, it, res = c
        return jnp.any(active(it, res))

    def body(c):
        v, it, res = c
        run = active(it, res)
        vn = op.sweep_min(v, consts, gamma, **p_kw)
        r = jnp.max(jnp.abs(vn - v), axis=0)
        return (jnp.where(run[None, :], vn, v), it + run.astype(it.dtype),
                jnp.where(run, r, res))

    init = (values0.T, jnp.zeros((n_b,), jnp.int32), jnp.full((n_b,), jnp.inf, values0.dtype))
    v, it, res = jax.lax.while_loop(cond, body, init)
    ev = op.expected_next(v, **p_kw).reshape(op.n_states, op.n_actions, n_b)
    q = cost_bar + gamma * jnp.moveaxis(ev, 2, 0)  # [B, S, A]
    return VIResult(values=v.T, policy=jnp.argmin(q, axis=2).astype(jnp.int32), q=q,
                    iterations=it, residual=res, converged=res < tol)


_vi_jit = jax.jit(_vi_core)


@functools.partial(jax.jit, static_argnames=("devices", "shard_probs"))
def _vi_sharded(op: TransitionOperator, cost_bar, probs, mass, gamma, tol, max_iters, values0,
                *, devices: tuple, shard_probs: bool) -> VIResult:
    """:func:`_vi_core` with the B problems split over a 1-D mesh of ``devices`` (B a multiple
    of the device count; no communication: each device sweeps its problems jointly, with the
    operator replicated). ``shard_probs``: probs [B, K] / mass [nnz, B] are split
    too (else shared, B' = 1)."""
    from jax.sharding import PartitionSpec as P

    mesh = mesh_1d(devices)
    p_spec = P(AXIS) if shard_probs else P()
    m_spec = None if mass is None else (P(None, AXIS) if shard_probs else P())

    def local(cb, pr, ms, v0):
        return _vi_core(op, cb, pr, ms, gamma, tol, max_iters, v0)

    fn = jax.shard_map(local, mesh=mesh, in_specs=(P(AXIS), p_spec, m_spec, P(AXIS)),
                       out_specs=P(AXIS), check_vma=False)
    return fn(cost_bar, probs, mass, values0)


def _batch_of(name, x, core_ndim):
    """Leading batch size of ``x`` (None if unbatched); ValueError if the rank is wrong."""
    nd = np.ndim(x)
    if nd == core_ndim:
        return None
    if nd == core_ndim + 1:
        return int(np.shape(x)[0])
    raise ValueError(f"{name}: expected {core_ndim} or {core_ndim + 1} dimensions, got shape "
                     f"{np.shape(x)}")


def value_iteration(table: TransitionTable, probs, cost=None, gamma=GAMMA, tol=DEFAULT_TOL,
                    max_iters: int = DEFAULT_MAX_ITERS, values0=None, *,
                    tradeoff_weights=None, operator: TransitionOperator | None = None,
                    dtype=None, batch_size: int | None = None,
                    devices=None, return_q: bool = True) -> VIResult:
    """Synchronous value iteration from V = 0 (or ``values0``) until max|dV| < tol, for one
    problem or a batch of B problems in one call.

    probs [K] or [B, K]: terrain probabilities. Exactly one of ``cost`` ([S, A, K] or
    [B, S, A, K], e.g. :func:`robustness_cost`) and ``tradeoff_weights`` ((W_R, W_E, W_S)
    [3] or [B, 3], the Eq. 6.1 cost). Batched inputs must share B (or be unbatched, i.e.
    shared by all problems). ``operator``: the table's
    :class:`~compassgait.mdp.operator.TransitionOperator` (build it once with
    ``TransitionOperator.from_table(table)`` and pass it to every solve of a sweep; without
    it, the operator restricted to the heights with positive probability is built on the
    first call and reused by later calls on the same table,
    :func:`~compassgait.mdp.operator.table_operator`).
    ``dtype``: float dtype of values and costs (default float64 when x64 is enabled; float32
    halves the memory traffic, see docs/mdp.md for its policy error; tol must then be
    >= ~1e-6 |V|). ``batch_size``: solve at most this many problems per jitted call (bounds
    the [B, S, A] cost and Q arrays). ``devices``: a batch is split over these devices, each
    sweeping its share jointly (default: every accelerator; on a CPU-only host one device,
    whose threads use every core, because the host's XLA devices of
    :mod:`compassgait.devices` share those cores: measured faster than splitting,
    docs/performance.md). ``return_q=False``: drop each chunk's Q as soon as it is solved
    (``q`` is then None), so a sweep over many problems holds only its values and policies
    (41 weight triples on a 99-action table: 0.8 GB less).

    Returns :class:`VIResult`: values [S], policy [S], q [S, A], iterations, residual,
    converged for one problem; the same with a leading [B] axis when any input is batched.
    Traceable in probs/cost/weights (``jax.vmap`` works); the table must be concrete.
    """
    if not isinstance(table, TransitionTable):
        raise ValueError("table: expected a compassgait.mdp.TransitionTable")
    if (cost is None) == (tradeoff_weights is None):
        raise ValueError("cost, tradeoff_weights: give exactly one (a cost tensor [S, A, K] "
                         "or Eq. 6.1 weight triples [3] / [B, 3])")
    shp = (table.n_states, table.n_actions, table.n_heights)
    bp = _batch_of("probs", probs, 1)
    if np.shape(probs)[-1] != table.n_heights:
        raise ValueError(f"probs: expected [K] or [B, K] with K = {table.n_heights}, got shape "
                         f"{np.shape(probs)}")
    p = concrete(probs)
    if p is not None:

        p = np.stack([discrete(row, np.asarray(table.heights)) for row in np.atleast_2d(p)])
    if cost is not None:
        bc = _batch_of("cost", cost, 3)
        if tuple(np.shape(cost)[-3:]) != shp:
            raise ValueError(f"cost: expected shape [S, A, K] = {list(shp)} (or [B, S, A, K]), "
                             f"got {np.shape(cost)}")
    else:
        bc = _batch_of("tradeoff_weights", tradeoff_weights, 1)
        w = concrete(tradeoff_weights)
        if w is not None:
            check_tradeoff_weights(w)
        elif np.shape(tradeoff_weights)[-1] != 3:
            raise ValueError(f"tradeoff_weights: expected [3] or [B, 3], got shape "
                             f"{np.shape(tradeoff_weights)}")
    g = concrete(gamma)
    if g is not None and not (0.0 <= float(g) < 1.0):
        raise ValueError(f"gamma={float(g)}: discount factor must lie in [0, 1)")
    t = concrete(tol)
    if t is not None and not float(t) > 0:
        raise ValueError(f"tol={float(t)}: must be > 0")
    if concrete(max_iters) is not None and int(max_iters) < 1:
        raise ValueError(f"max_iters={max_iters}: must be >= 1")
    sizes = {x for x in (bp, bc) if x is not None}
    if len(sizes) > 1:
        raise ValueError(f"probs, cost/tradeoff_weights: batch sizes differ ({sorted(sizes)})")
    batched = bool(sizes)
    n_b = sizes.pop() if sizes else 1
    if batch_size is not None and int(batch_size) < 1:
        raise ValueError(f"batch_size={batch_size}: must be >= 1")
    v0 = None
    if values0 is not None:
        v0 = jnp.asarray(values0)
        if v0.shape not in ((table.n_states,), (n_b, table.n_states)):
            raise ValueError(f"values0: expected [S] or [B, S] with S = {table.n_states}, got "
                             f"{v0.shape}")
    if operator is None:
        if isinstance(table.next_index, jax.core.Tracer):
            raise ValueError("table: must be concrete (build the TransitionOperator outside "
                             "jit/vmap and pass operator=)")
        support = None if p is None else np.any(p > 0, axis=0)
        operator = table_operator(table, support=support)  # built once per table
    else:
        if not isinstance(operator, TransitionOperator):
            raise ValueError("operator: expected a compassgait.mdp.operator.TransitionOperator")
        if (operator.n_states, operator.n_actions, operator.n_heights) != shp:
            got = [operator.n_states, operator.n_actions, operator.n_heights]
            raise ValueError(f"operator: built for [S, A, K] = {got}, table is {list(shp)}")
        if p is not None:
            operator.check_probs_support(p)
    if dtype is None:
        dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    step = n_b if batch_size is None else min(int(batch_size), n_b)
    parts = []
    for lo in range(0, n_b, step):
        sl = slice(lo, min(lo + step, n_b))
        part = _solve_chunk(table, operator, probs, bp, cost, tradeoff_weights, bc, sl,
                            gamma, tol, max_iters, v0, dtype, devices)
        parts.append(part if return_q else eqx.tree_at(lambda r: r.q, part, None,
                                                         is_leaf=lambda x: x is None))
    res = parts[0] if len(parts) == 1 else jax.tree_util.tree_map(
        lambda *xs: jnp.concatenate(xs), *parts)
    return res if batched else jax.tree_util.tree_map(lambda x: x[0], res)


def _solve_chunk(table, op, probs, bp, cost, weights, bc, sl, gamma, tol, max_iters, v0,
                 dtype, devices=None) -> VIResult:
    n = sl.stop - sl.start
    pr = jnp.asarray(probs, dtype)
    pr = pr[sl] if bp is not None else pr[None]  # [B', K]
    if cost is not None:
        c = jnp.asarray(cost, dtype)
        c = c[sl] if bc is not None else c[None]
        cbar = jnp.einsum("bsak,bk->bsa", c, pr) if c.shape[0] == pr.shape[0] else (
            jnp.einsum("sak,bk->bsa", c[0], pr) if c.shape[0] == 1
            else jnp.einsum("bsak,k->bsa", c, pr[0]))
    else:
        w = jnp.asarray(weights, dtype)
        w = w[sl] if bc is not None else w[None]
        terms = jnp.stack([expected_cost_terms(table, pr[i]).astype(dtype)
                           for i in range(pr.shape[0])])  # [B', 3, S, A]
        cbar = -(jnp.einsum("bi,bisa->bsa", w, terms) if terms.shape[0] == w.shape[0]
                 else jnp.einsum("bi,isa->bsa", w, terms[0]))
    cbar = jnp.broadcast_to(cbar, (n,) + cbar.shape[1:])
    if v0 is None:
        vals0 = jnp.zeros((n, table.n_states), dtype)
    else:
        vals0 = jnp.broadcast_to(jnp.asarray(v0, dtype).reshape(-1, table.n_states)[
            sl if v0.ndim == 2 else slice(0, 1)], (n, table.n_states))
    mass = None if op.single_height else op.entry_probs(pr, dtype)
    scalars = (jnp.asarray(gamma, dtype), jnp.asarray(tol, dtype),
               jnp.asarray(max_iters, jnp.int32))
    if devices is None:
        # CPU "devices" (compassgait.devices splits the host into one per core) share the
        # host's cores, and one joint sweep of all B problems uses them all: measured 14.7 s
        # on one device against 16.3 s split over two, 12 problems (docs/performance.md).
        # Accelerators each bring their own compute: split the problems over them.
        devs = tuple(d for d in jax.devices() if d.platform != "cpu") or tuple(jax.devices()[:1])
    else:
        devs = tuple(devices)
    if len(devs) > 1 and n > 1 and jax.process_count() == 1:
        # split the problems over the devices, each sweeping its share jointly; pad B to a
        # multiple of the device count with copies of the last problem
        d = min(len(devs), n)
        devs = devs[:d]
        pad = (-n) % d
        shard_probs = pr.shape[0] == n

        def padded(x, axis=0):
            if pad == 0:
                return x
            last = jax.lax.slice_in_dim(x, x.shape[axis] - 1, x.shape[axis], axis=axis)
            return jnp.concatenate([x] + [last] * pad, axis=axis)

        res = _vi_sharded(op, padded(cbar), padded(pr) if shard_probs else pr,
                          None if mass is None else (padded(mass, 1) if shard_probs else mass),
                          *scalars, padded(vals0), devices=devs, shard_probs=shard_probs)
        return jax.tree_util.tree_map(lambda x: x[:n], res)
    return _vi_jit(op, cbar, pr, mass, *scalars, vals0)


def solve_weights(table: TransitionTable, probs, weights, *, gamma=GAMMA, tol=DEFAULT_TOL,
                  max_iters: int = DEFAULT_MAX_ITERS, batch_size: int | None = None,
                  operator: TransitionOperator | None = None, dtype=None,
                  return_q: bool = True) -> VIResult:
    """Synchronous VI (Eq. 5.1 with the Eq. 6.1 cost) for B weight triples [B, 3] at once:
    :func:`value_iteration` with ``tradeoff_weights``. Returns a :class:`VIResult` with a
    leading [B] axis (values [B, S], policy [B, S], q [B, S, A], ...), also for one triple.
    """
    w = check_tradeoff_weights(weights)
    return value_iteration(table, probs, None, gamma, tol, max_iters,
                           tradeoff_weights=w, operator=operator, dtype=dtype,
                           batch_size=batch_size, return_q=return_q)


# --- VI on any operator (an interpolated one included) -------------------------------------


OperatorVIResult = VIResult
"""VI on an operator for B costs returns the synchronous VI's result type, with a leading [B]
axis: values [B, S], policy [B, S] (int32, argmin Q, lowest index on ties), q [B, S, A],
iterations [B], residual [B], converged [B]."""


def operator_value_iteration(op, probs, cost_bar, gamma=0.9, tol=1e-10,
                             max_iters: int = 10_000) -> OperatorVIResult:
    """Synchronous VI (Eq. 5.1, V(fall) = 0) on ``op`` for expected costs cost_bar [S, A] or
    [B, S, A], under ``probs`` [K] (shared by all B problems) or [B, K] (one terrain per
    problem, e.g. a roughness sweep: the B problems still share one pass over the operator's
    indices per sweep).

    The same core as :func:`value_iteration` (the B problems
    swept together, each frozen at its own convergence,
    :meth:`~compassgait.mdp.operator.TransitionOperator.sweep_min`), for costs already
    averaged over the heights. An interpolated operator (rows of up to 5 K entries)
    gets the padded bucket layout from ``TransitionOperator.from_successors``
    (``layout="auto"``), whose unrolled terms stay bounded whatever the row widths.
    """
    c = jnp.asarray(cost_bar)
    if c.ndim == 2:
        c = c[None]
    if c.ndim != 3 or c.shape[1:] != (op.n_states, op.n_actions):
        raise ValueError(f"cost_bar: expected [B, S, A] with S, A = {op.n_states}, "
                         f"{op.n_actions}, got {tuple(np.shape(cost_bar))}")
    if not 0.0 <= float(gamma) < 1.0:
        raise ValueError(f"gamma={gamma}: must lie in [0, 1)")
    p = jnp.asarray(probs, c.dtype)
    if p.shape != (op.n_heights,) and p.shape != (c.shape[0], op.n_heights):
        raise ValueError(f"probs: expected [K] = [{op.n_heights}] or [B, K] = "
                         f"[{c.shape[0]}, {op.n_heights}], got {tuple(p.shape)}")
    op.check_probs_support(np.asarray(p))
    p = jnp.atleast_2d(p)  # [B', K], B' = 1 (shared) or B
    mass = None if op.single_height else op.entry_probs(p, c.dtype)
    return _vi_jit(op, c, p, mass, jnp.asarray(gamma, c.dtype), jnp.asarray(tol, c.dtype),
                   jnp.asarray(max_iters, jnp.int32),
                   jnp.zeros((c.shape[0], op.n_states), c.dtype))


__all__ = [
    "DEFAULT_MAX_ITERS", "DEFAULT_TOL", "GAMMA", "OperatorVIResult", "VIResult", "bellman_q",
    "check_vi_inputs", "operator_value_iteration", "solve_weights", "value_iteration",
]
