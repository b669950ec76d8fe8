"""The sparse transition operator of value iteration, built once per table.

Interface (stable; other modules build on it)
----------------------------------------------
::

    op = TransitionOperator.from_table(table)                # nearest-bin successors (V = 1)
    op = TransitionOperator.from_successors(index, weight)   # generic weighted successors
    mass = op.entry_probs(probs)                  # probs [K] or [B, K] -> [nnz, B] (traceable)
    ev = op.expected_next(values, mass)          # values [S, B] -> [S * A, B]: sum_j P V(j)
    q = op.q_values(values, mass, cost_bar, gamma)   # [S, A, B]

``from_successors(index, weight)`` takes ``index [S, A, K, V]`` (int, state numbering of the
table: 0 = fall, 1..N grid states) and ``weight [S, A, K, V]`` (>= 0): successor state
``index[s, a, k, v]`` carries weight ``weight[s, a, k, v]`` when terrain height k occurs. The
nearest-bin table is V = 1, weight 1 (``from_table``); simplex interpolation is V = 5 (the
issue-11 ``interpolation_weights(grid, states, rule) -> (index [N, V], weight [N, V])``
reshaped to [S, A, K, V]). Weight on index 0, or weight not assigned to any grid state, is
the fall: V(fall) = 0, so it contributes nothing to the backup (the cost of a step that
falls is in ``cost_bar``). Row 0 (the fall state itself) is dropped whatever it holds.

What is built (host side, NumPy, once)
--------------------------------------
For every row r = s * A + a the successors of all heights are merged: entry (r, j) collects
every (k, v) with ``index == j``; its probability for a terrain distribution p [K] is

    P(r, j) = sum_{(k, v) -> j} weight[s, a, k, v] p_k                       (entry_probs)

computed once per solve from the stored contributions (entry, k, weight), not once per
sweep. Zero-weight and fall successors are never stored; heights whose probability is 0 for
every problem of a solve cost nothing in ``entry_probs`` and give P = 0 entries in the
sweep (``support=`` at build time drops them from the layout instead).

The sweep layout is bucketed ELL: rows are grouped by their number of merged successors w,
and each bucket holds ``cols [R_w, w]`` and the bucket's masses ``[R_w, w, B]``; a bucket's
backup is a gather of ``V[cols]`` rows (all B problems at once: values are stored [S, B], so
one index fetches B contiguous values) reduced over the static width axis. The concatenated
bucket results are put back into (s, a) order by one gather. See docs/performance.md for the
measured layouts (this one vs CSR + segment_sum and entries sorted by successor).

Everything after the build is traceable and runs on any JAX backend (CPU or GPU).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from compassgait.mdp.grid import FALL_STATE

BUCKET_WIDTHS_MAX_EXACT = 24
"""Rows of width <= this get a bucket of exactly their width; wider rows are padded to the
next power of two (only interpolated operators, V > 1, have such rows)."""


def _bucket_width(w: np.ndarray) -> np.ndarray:
    """Bucket width for row widths ``w`` (exact up to BUCKET_WIDTHS_MAX_EXACT, then 2^n)."""
    w = np.asarray(w, np.int64)
    pow2 = np.where(w > 0, 2 ** np.ceil(np.log2(np.maximum(w, 1))).astype(np.int64), 0)
    return np.where(w <= BUCKET_WIDTHS_MAX_EXACT, w, pow2)


class Bucket(eqx.Module):
    """Rows of one width: ``cols [R_w, w]`` (int32 successor states; padding points to the
    fall state 0 with mass 0), ``offset``/``n_rows``/``width`` (static) locate its entries
    in the flat entry list: entries ``offset .. offset + n_rows * width`` row-major."""

    cols: jnp.ndarray
    offset: int = eqx.field(static=True)
    n_rows: int = eqx.field(static=True)
    width: int = eqx.field(static=True)


class TransitionOperator(eqx.Module):
    """Merged, fall-folded sparse transition operator [S * A, S] over K heights.

    Build with :meth:`from_table` or :meth:`from_successors` (see the module docstring).

    Fields: ``buckets`` (tuple of :class:`Bucket`, row-bucketed ELL of the merged entries);
    ``row_order [S * A]`` (int32): position of row r = s * A + a in the concatenated bucket
    output (rows without successors point to a zero row at the end); ``contrib_entry [C]``
    (int32, sorted), ``contrib_height [C]`` (int32), ``contrib_weight [C]`` (float64): the
    C contributions (entry, k, weight) that make up the entry masses; ``entry_row [nnz]``,
    ``entry_col [nnz]`` (int32; padding has row -1, col 0) describe the flat entries for
    host-side use (MFPT chain matrices, SciPy baselines). Sizes ``n_states`` S,
    ``n_actions`` A, ``n_heights`` K, ``n_entries`` nnz (incl. padding) are static.
    """

    buckets: tuple
    row_order: jnp.ndarray
    contrib_entry: jnp.ndarray
    contrib_height: jnp.ndarray
    contrib_weight: jnp.ndarray
    entry_row: jnp.ndarray
    entry_col: jnp.ndarray
    n_states: int = eqx.field(static=True)
    n_actions: int = eqx.field(static=True)
    n_heights: int = eqx.field(static=True)
    n_entries: int = eqx.field(static=True)

    # --- construction (host) --------------------------------------------------------------

    @classmethod
    def from_table(cls, table, support=None) -> TransitionOperator:
        """Operator of a :class:`~compassgait.mdp.TransitionTable` (nearest-bin successors).

        ``support [K]`` (bool, optional): heights to keep; heights outside it must then have
        probability 0 in every solve that uses the operator (checked by
        :func:`compassgait.mdp.value_iteration.value_iteration`).
        """
        idx = np.asarray(table.next_index)
        if idx.ndim != 3:
            raise ValueError(f"table.next_index: expected [S, A, K], got shape {idx.shape}")
        return cls.from_successors(idx[..., None], None, support=support)

    @classmethod
    def from_successors(cls, index, weight=None, *, support=None) -> TransitionOperator:
        """Operator of generic weighted successors.

        index [S, A, K, V] (int; 0 = fall, 1..S-1 grid states), weight [S, A, K, V] (>= 0,
        finite; None = all 1, i.e. V = 1 nearest-bin successors). ``support [K]`` (bool):
        heights to keep (default all). Entries with index 0 or weight 0, and row s = 0,
        are dropped; equal successors of one (s, a) are merged.
        """
        idx = np.asarray(index)
        if idx.ndim != 4 or idx.shape[0] < 1:
            raise ValueError(f"index: expected shape [S, A, K, V], got {idx.shape}")
        if not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(f"index: expected integer state indices, got dtype {idx.dtype}")
        n_s, n_a, n_k, n_v = idx.shape
        if idx.size and (idx.min() < 0 or idx.max() >= n_s):
            raise ValueError(f"index: state indices must lie in [0, {n_s}) (0 = fall), got "
                             f"{idx.min()}..{idx.max()}")
        if weight is not None:
            w = np.asarray(weight, dtype=np.float64)
            if w.shape != idx.shape:
                raise ValueError(f"weight: expected shape {idx.shape} (as index), got {w.shape}")
            if not np.all(np.isfinite(w)) or np.any(w < 0):
                raise ValueError("weight: must be finite and >= 0")
        keep = idx != FALL_STATE
        if weight is not None:
            keep &= w != 0
        keep[0] = False
        if support is not None:
            sup = np.asarray(support, bool)
            if sup.shape != (n_k,):
                raise ValueError(f"support: expected bool [K] = [{n_k}], got {sup.shape}")
            keep &= sup[None, None, :, None]
        flat = np.flatnonzero(keep.ravel())
        row = flat // (n_k * n_v)
        hk = ((flat // n_v) % n_k).astype(np.int32)
        col = idx.ravel()[flat].astype(np.int64)
        cw = np.ones(flat.size) if weight is None else w.ravel()[flat]
        del keep, flat
        return cls._build(row, col, hk, cw, n_s, n_a, n_k)

    @classmethod
    def _build(cls, row, col, hk, cw, n_s, n_a, n_k) -> TransitionOperator:
        n_rows = n_s * n_a
        key = row * n_s + col
        uniq, inverse = np.unique(key, return_inverse=True)
        e_row = uniq // n_s
        e_col = (uniq % n_s).astype(np.int32)
        width = np.bincount(e_row, minlength=n_rows)
        bw = _bucket_width(width)
        # position of each merged entry within its row
        starts = np.concatenate([[0], np.cumsum(width)[:-1]])
        pos_in_row = np.arange(uniq.size) - starts[e_row]
        buckets, flat_pos = [], np.empty(uniq.size, np.int64)
        row_order = np.full(n_rows, -1, np.int64)
        entry_row, entry_col = [], []
        offset, out_row = 0, 0
        for wb in np.unique(bw[bw > 0]):
            rows = np.flatnonzero(bw == wb)
            nr = rows.size
            local = np.full(n_rows, -1, np.int64)
            local[rows] = np.arange(nr)
            sel = bw[e_row] == wb
            lin = local[e_row[sel]] * wb + pos_in_row[sel]
            cols = np.zeros(nr * wb, np.int32)
            cols[lin] = e_col[sel]
            er = np.repeat(rows, wb).astype(np.int32)
            pad = np.ones(nr * wb, bool)
            pad[lin] = False
            er[pad] = -1
            flat_pos[np.flatnonzero(sel)] = offset + lin
            buckets.append(Bucket(cols=jnp.asarray(cols.reshape(nr, int(wb))), offset=offset,
                                  n_rows=int(nr), width=int(wb)))
            entry_row.append(er)
            entry_col.append(cols)
            row_order[rows] = out_row + np.arange(nr)
            offset += nr * int(wb)
            out_row += nr
        row_order[row_order < 0] = out_row  # rows without successors: the zero row
        c_entry = flat_pos[inverse]
        order = np.argsort(c_entry, kind="stable")
        cat = (lambda xs, dt: np.concatenate(xs).astype(dt) if xs else np.zeros(0, dt))
        return cls(buckets=tuple(buckets), row_order=jnp.asarray(row_order, jnp.int32),
                   contrib_entry=jnp.asarray(c_entry[order], jnp.int32),
                   contrib_height=jnp.asarray(hk[order], jnp.int32),
                   contrib_weight=jnp.asarray(cw[order], jnp.float64
                                              if jax.config.jax_enable_x64 else jnp.float32),
                   entry_row=jnp.asarray(cat(entry_row, np.int32)),
                   entry_col=jnp.asarray(cat(entry_col, np.int32)),
                   n_states=int(n_s), n_actions=int(n_a), n_heights=int(n_k),
                   n_entries=int(offset))

    # --- traced use ----------------------------------------------------------------------

    @property
    def n_rows(self) -> int:
        """S * A."""
        return self.n_states * self.n_actions

    @property
    def n_stored(self) -> int:
        """Stored (merged, non-padding) entries."""
        return int(np.sum(np.asarray(self.entry_row) >= 0))

    def entry_probs(self, probs, dtype=None):
        """Entry masses [nnz, B] for probs [K] (B = 1) or [B, K]: sum of weight * p_k.

        Traceable; runs once per solve. Padding entries get 0.
        """
        p = jnp.atleast_2d(jnp.asarray(probs))
        dtype = p.dtype if dtype is None else dtype
        vals = self.contrib_weight.astype(dtype)[:, None] * p.T.astype(dtype)[
            self.contrib_height]
        return jax.ops.segment_sum(vals, self.contrib_entry, num_segments=self.n_entries,
                                   indices_are_sorted=True)

    def expected_next(self, values, mass):
        """sum_j P(r, j) V(j, b) for every row r = s * A + a: values [S, B], mass [nnz, B'] (B'
        = B, or 1 shared by all problems) -> [S * A, B]."""
        b = values.shape[1]
        outs = []
        for bk in self.buckets:
            m = jax.lax.slice_in_dim(mass, bk.offset, bk.offset + bk.n_rows * bk.width)
            m = m.reshape(bk.n_rows, bk.width, m.shape[-1])
            outs.append(jnp.sum(m * values[bk.cols], axis=1))
        outs.append(jnp.zeros((1, b), values.dtype))
        return jnp.concatenate(outs, axis=0)[self.row_order]

    def q_values(self, values, mass, cost_bar, gamma):
        """Q [S, A, B] = cost_bar [S, A, B] + gamma * expected_next (values [S, B])."""
        ev = self.expected_next(values, mass).reshape(self.n_states, self.n_actions, -1)
        return cost_bar + gamma * ev


__all__ = ["Bucket", "TransitionOperator"]
