"""The sparse transition operator of value iteration, built once per table.

Interface (stable; other modules build on it)
----------------------------------------------
::

    op = TransitionOperator.from_table(table)                # nearest-bin successors (V = 1)
    op = TransitionOperator.from_successors(index, weight)   # generic weighted successors
    mass = op.entry_probs(probs)                 # probs [K] or [B, K] -> [nnz, B] (traceable)
    q = op.q_values(values, mass, cost_bar, gamma)   # values [S, B] -> Q [S, A, B]
    v_new, q = op.backup_1d(v, cost_bar, gamma, probs=p)   # one problem, V [S], p [K]
    op.entry_row, op.entry_col                   # [nnz] flat entries (row = s * A + a; -1 pad)

Solvers use :func:`compassgait.mdp.value_iteration.value_iteration` (``operator=op``), which
runs the faster height-indexed sweep (:meth:`TransitionOperator.backup`) when it applies.

``from_successors(index, weight)`` takes ``index [S, A, K, V]`` (int, state numbering of the
table: 0 = fall, 1..N grid states) and ``weight [S, A, K, V]`` (>= 0): successor state
``index[s, a, k, v]`` carries weight ``weight[s, a, k, v]`` when terrain height k occurs. The
nearest-bin table is V = 1, weight 1 (``from_table``); simplex interpolation is V = 5
(:func:`compassgait.mdp.interpolation.interpolation_weights` reshaped to [S, A, K, V]). Weight
on index 0, or weight not assigned to any grid state, is the fall: V(fall) = 0, so it
contributes nothing to the backup (the cost of a step that falls is in ``cost_bar``). Row 0
(the fall state itself) is dropped whatever it holds.

What is built (host side, NumPy, once per table)
------------------------------------------------
For every row r = s * A + a the successors of all heights are merged: entry (r, j) collects
every (k, v) with ``index == j``; its mass for a terrain distribution p [K] is

    P(r, j) = sum_{(k, v) -> j} weight[s, a, k, v] p_k                       (entry_probs)

Fall successors, zero weights and heights outside ``support`` are never stored. On the real
25,651 x 54 x 17 walking table no two heights of one (s, a) share a successor (8,206,324
non-fall entries, 8,206,324 distinct (s, a, j)), so each entry there has exactly one height
(``single_height``): the sweep then forms P = w p_k on the fly from a per-entry height index
(uint8) and a [K, B] probability table, and B terrain distributions share one pass over the
indices. Operators with merged heights (interpolation) use the per-entry masses
``entry_probs`` instead, computed once per solve.

Layouts (chosen by measurement, docs/performance.md). ``"slots"`` (the default for a
nearest-bin table whose heights never share a successor, unless it pads more than
``SLOTS_MAX_PAD``): one block ``cols [K', R]`` over the R rows with entries, in (s, a) order,
slot i holding the successor at the i-th kept height (state S, a zero row the sweep appends
to V, where that height falls). Its backup is the unrolled sum over the K' slots of
``p_k * V[cols[i]]``, p_k a scalar per slot, so one fusion writes the row sums with no
per-entry height and no copy; the min stage's padding repeats a state's own row. On the
walking table it holds 1.26x the entries of the buckets and sweeps 12 problems 1.84x faster
(one problem about the same). Otherwise: bucketed ELL, *slot-major*. Rows are
grouped by their number of entries w; a bucket holds ``cols [w, R_w]`` (and ``heights``,
``weights`` [w, R_w]); its backup is the unrolled sum over the w slots of
``P[slot] * V[cols[slot]]`` -- elementwise loop fusions of 1-D gathers, which XLA:CPU runs
about 20x faster than a gather fused into a reduction over a [R_w, w] axis. One 1-D gather
(``out_order``) puts the bucket results back into (s, a) order for the min over actions.
A batch of B problems runs the 1-D sweep per problem inside one jitted loop: every layout
tried that gathers [B]-rows ([S, B] values) lost more in the final permutation of the
[S * A, B] results (a random gather from 133 MB at B = 12) than it saved on the indices.

Everything after the build is traceable and runs on any JAX backend (CPU or GPU).

Built once per table: :func:`table_operator` returns the operator of a table's successors from
a small in-memory cache (the last :data:`OPERATOR_CACHE_SIZE` operators, keyed by the content
digest of ``next_index``, the support and the layout, so a changed table never meets a stale
operator); :func:`compassgait.mdp.value_iteration.value_iteration` without ``operator=`` uses
it, so repeated solves on one table build its operator once.
"""

from __future__ import annotations

import collections
import hashlib
import threading
import weakref
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from compassgait.mdp.grid import FALL_STATE


class Bucket(eqx.Module):
    """Rows with ``width`` entries each (static ``n_rows`` R_w, ``offset`` of its first entry
    in the flat entry list, which stores the bucket slot-major: entry ``offset + i * R_w + j``
    is slot i of the bucket's row j). ``cols [w, R_w]`` (successor states, :func:`col_dtype`),
    ``heights [w, R_w]`` (uint8 height index; None unless the operator is single-height),
    ``weights [w, R_w]`` (None when every weight is 1, as in a table). Static
    ``slot_heights`` (w ints, or empty): slot i's height when every row of the bucket has the
    same height there (as in the rows that keep all K heights: slot i is height i), else -1;
    the sweep then reads p_k as a scalar instead of gathering it per entry."""

    cols: jnp.ndarray
    heights: jnp.ndarray | None
    weights: jnp.ndarray | None
    offset: int = eqx.field(static=True)
    n_rows: int = eqx.field(static=True)
    width: int = eqx.field(static=True)
    slot_heights: tuple = eqx.field(static=True, default=())


class TransitionOperator(eqx.Module):
    """Merged, fall-folded sparse transition operator [S * A, S] over K heights.

    Build with :meth:`from_table` or :meth:`from_successors` (see the module docstring).

    Fields: ``buckets`` (tuple of :class:`Bucket`); ``out_order [S * A]`` (uint32): for row
    r = s * A + a, its position in the concatenated bucket results (rows without entries
    point to a zero row at the end); ``contrib_entry [C]`` (int32, sorted),
    ``contrib_height [C]`` (uint32), ``contrib_weight [C]``: the C contributions (entry, k,
    weight) that make up the entry masses; ``entry_row [nnz]``, ``entry_col [nnz]`` (int32)
    the flat entries (row = s * A + a) for host-side use (MFPT chain matrices, SciPy
    baselines). The sweep's min stage (:meth:`sweep_min`): ``result_row [R]`` (uint32) the
    row r of each of the R bucket results (rows with at least one entry), ``row_empty [S * A]``
    (bool) rows without entries (their Q is the cost alone), ``min_pad [M, S]`` (uint32; M
    the largest number of non-empty rows of a state): ``min_pad[j, s]`` is the bucket-result
    position of state s's j-th non-empty row, or R (the sweep's +inf past the results) where
    s has no more (``"slots"`` layout: s's first row, and ``min_valid [S]`` (bool) masks the
    states without one; None for the other layouts). Static: ``n_states`` S,
    ``n_actions`` A, ``n_heights`` K, ``n_entries`` nnz (padded layout: with its padding
    slots), ``single_height`` (every entry has one height), ``support`` (tuple of K bools:
    the heights kept at build time).
    """

    buckets: tuple
    out_order: jnp.ndarray
    contrib_entry: jnp.ndarray
    contrib_height: jnp.ndarray
    contrib_weight: jnp.ndarray
    entry_row: jnp.ndarray
    entry_col: jnp.ndarray
    seg_perm: jnp.ndarray | None
    seg_cols: jnp.ndarray | None
    seg_ids: jnp.ndarray | None
    seg_heights: jnp.ndarray | None
    seg_weights: jnp.ndarray | None
    result_row: jnp.ndarray
    row_empty: jnp.ndarray
    min_pad: jnp.ndarray
    min_valid: jnp.ndarray | None
    n_states: int = eqx.field(static=True)
    n_actions: int = eqx.field(static=True)
    n_heights: int = eqx.field(static=True)
    n_entries: int = eqx.field(static=True)
    single_height: bool = eqx.field(static=True)
    support: tuple = eqx.field(static=True)
    n_results: int = eqx.field(static=True)
    layout: str = eqx.field(static=True)

    # --- construction (host) --------------------------------------------------------------

    @classmethod
    def from_table(cls, table, support=None, layout: str = "auto") -> TransitionOperator:
        """Operator of a :class:`~compassgait.mdp.TransitionTable` (nearest-bin successors).

        ``support [K]`` (bool, optional): heights to keep; heights outside it must then have
        probability 0 in every solve that uses the operator (checked by
        :func:`compassgait.mdp.value_iteration.value_iteration`).
        """
        idx = np.asarray(table.next_index)
        if idx.ndim != 3:
            raise ValueError(f"table.next_index: expected [S, A, K], got shape {idx.shape}")
        if layout in ("auto", "slots"):
            sup = _check_index(idx[..., None], support)
            op = cls._from_nearest(idx, sup, check_pad=layout == "auto")
            if op is not None:
                return op
        return cls.from_successors(idx[..., None], None, support=support, layout=layout)

    @classmethod
    def _from_nearest(cls, idx, sup, check_pad: bool) -> TransitionOperator | None:
        """The ``"slots"`` operator of nearest-bin successors idx [S, A, K] (checked), built
        straight from the [S, A, K] array: the same arrays as :meth:`_build` gives (a test
        compares them), without sorting the entries (the real table: 8.2 M entries, 3.7 s
        CPU in ``_build``, ~0.3 s here). None when the slots layout does not apply: two kept
        heights of one (s, a) share a successor, no entries, or (``check_pad``) the slots
        would hold more than ``SLOTS_MAX_PAD`` x the entries."""
        n_s, n_a, n_k = idx.shape
        sup_h = np.flatnonzero(sup)  # the heights kept, in order
        n_kept = int(sup_h.size)
        sub = idx.reshape(n_s * n_a, n_k)
        if n_kept != n_k:
            sub = sub[:, sup_h]
        keep = sub != FALL_STATE  # [S * A, K']
        keep[:n_a] = False  # the fall state's own rows
        width = np.count_nonzero(keep, axis=1)
        rows = np.flatnonzero(width)  # rows with entries, in (s, a) order
        nr = int(rows.size)
        nnz = int(width.sum())
        if nnz == 0 or (check_pad and n_kept * nr > SLOTS_MAX_PAD * nnz):
            return None
        kept = keep[rows].T  # [K', R]
        cols = np.where(kept, sub[rows].T, n_s)  # a missing height reads state S (zero row)
        # one height per entry: within a row, no two kept heights name the same successor
        mark = np.where(kept, cols, n_s + 1 + np.arange(n_kept)[:, None])
        mark = np.sort(mark.astype(np.uint16 if n_s + 1 + n_kept < 2**16 else np.int64).T,
                       axis=1)  # [R, K'] rows sorted: a shared successor is two equal neighbours
        if np.any(mark[:, 1:] == mark[:, :-1]):
            return None
        del mark
        out_pos = np.full(n_s * n_a, -1, np.int64)
        out_pos[rows] = np.arange(nr)
        row_empty = out_pos < 0
        result_row, min_pad, min_valid = _min_stage(row_empty, out_pos, n_s, n_a, nr,
                                                    slots=True)
        out_pos[row_empty] = nr
        flat = kept.ravel()
        entry_row = np.where(kept, rows[None, :].astype(np.int32), np.int32(-1)).ravel()
        entry_col = np.where(kept, cols, 0).astype(np.int32, copy=False).ravel()
        c_entry = np.flatnonzero(flat)  # slot-major positions of the entries, sorted
        c_height = sup_h[c_entry // nr]
        bucket = Bucket(cols=_put(cols.astype(col_dtype(n_s + 1))), heights=None,
                        weights=None, offset=0, n_rows=nr, width=n_kept,
                        slot_heights=tuple(int(x) for x in sup_h))
        fdt = np.dtype(_float())
        return cls(buckets=(bucket,), out_order=_put(out_pos.astype(INDEX_DTYPE)),
                   contrib_entry=_put(c_entry.astype(np.int32)),
                   contrib_height=_put(c_height.astype(INDEX_DTYPE)),
                   contrib_weight=_put(np.ones(c_entry.size, fdt)),
                   entry_row=_put(entry_row), entry_col=_put(entry_col),
                   seg_perm=None, seg_cols=None, seg_ids=None, seg_heights=None,
                   seg_weights=None, result_row=_put(result_row.astype(INDEX_DTYPE)),
                   row_empty=_put(row_empty),
                   min_pad=_put(min_pad.astype(INDEX_DTYPE)),
                   min_valid=None if min_valid is None else _put(np.asarray(min_valid)),
                   n_states=int(n_s), n_actions=int(n_a), n_heights=int(n_k),
                   n_entries=int(n_kept * nr), single_height=True,
                   support=tuple(bool(x) for x in sup), n_results=nr, layout="slots")

    @classmethod
    def from_successors(cls, index, weight=None, *, support=None,
                        layout: str = "auto") -> TransitionOperator:
        """Operator of generic weighted successors.

        index [S, A, K, V] (int; 0 = fall, 1..S-1 grid states), weight [S, A, K, V] (>= 0,
        finite; None = all 1, i.e. V = 1 nearest-bin successors). ``support [K]`` (bool):
        heights to keep (default all). Entries with index 0 or weight 0, and row s = 0,
        are dropped; equal successors of one (s, a) are merged. ``layout``: ``"buckets"``
        (bucketed ELL, one bucket per row width, unrolled per slot: the fast sweep),
        ``"padded"`` (the same, with rows padded up to a few width classes,
        :func:`width_classes`; padding slots hold successor 0 with mass 0 and
        ``entry_row`` -1), ``"segments"`` (entries sorted by row, one segment sum; measured
        1.8x slower per sweep than padded on the full simplex operator) or ``"auto"``
        (buckets unless they would unroll more than ``MAX_UNROLLED_TERMS`` slot terms, as
        interpolated operators with rows of up to 5 K entries do; then padded), except that
        an operator with unit weights and one height per entry (a nearest-bin table) gets
        ``"slots"`` (one slot per kept height, rows in (s, a) order; see the module doc)
        when its slots hold at most ``SLOTS_MAX_PAD`` x its entries.
        """
        if layout not in LAYOUTS:
            raise ValueError(f"layout={layout!r}: expected one of {LAYOUTS}")
        idx = np.asarray(index)
        sup = _check_index(idx, support)
        n_s, n_a, n_k, n_v = idx.shape
        w = None
        if weight is not None:
            w = np.asarray(weight, dtype=np.float64)
            if w.shape != idx.shape:
                raise ValueError(f"weight: expected shape {idx.shape} (as index), got {w.shape}")
            if not np.all(np.isfinite(w)) or np.any(w < 0):
                raise ValueError("weight: must be finite and >= 0")
        keep = idx != FALL_STATE
        if w is not None:
            keep &= w != 0
        keep[0] = False
        keep &= sup[None, None, :, None]
        flat = np.flatnonzero(keep.ravel())
        del keep
        row = flat // (n_k * n_v)
        hk = ((flat // n_v) % n_k).astype(np.int32)
        col = idx.ravel()[flat].astype(np.int64)
        cw = np.ones(flat.size) if w is None else w.ravel()[flat]
        unit = w is None or bool(np.all(cw == 1.0))
        del flat
        en = _entries(row, col, hk, cw, n_s, n_s * n_a)
        del row, col  # the entries hold what the build needs of them
        return cls._build(en, hk, cw, unit, n_s, n_a, n_k, tuple(bool(x) for x in sup),
                          layout)

    @classmethod
    def _build(cls, en, hk, cw, unit, n_s, n_a, n_k, support,
               layout="auto") -> TransitionOperator:
        n_rows = n_s * n_a
        width = en.width
        sup_h = np.flatnonzero(np.asarray(support, bool))  # the heights kept, in order
        layout = _choose_layout(layout, en, unit, sup_h)
        # bucket width of each row: its own width, or (padded) its width class
        bwidth = width_classes(width) if layout == "padded" else width
        buckets, flat_pos = [], np.empty(en.n_entries, np.int64)
        out_pos = np.full(n_rows, -1, np.int64)
        entry_row, entry_col = [], []
        offset, done_rows = 0, 0
        if layout == "slots":
            bucket, er, ec, lin, rows = _slots_bucket(en, sup_h, n_s, n_k, n_rows)
            buckets.append(bucket)
            entry_row.append(er)
            entry_col.append(ec)
            flat_pos[:] = lin
            out_pos[rows] = np.arange(rows.size)
            offset, done_rows = sup_h.size * rows.size, rows.size
        # the slots layout holds every row in its one block: no width buckets
        bucket_widths = [] if layout == "slots" else np.unique(bwidth[width > 0])
        for wb in (int(x) for x in bucket_widths):
            bucket, er, ec, pos, sel, rows = _width_bucket(
                en, wb, bwidth, n_s=n_s, n_rows=n_rows, unit=unit, padded=layout == "padded",
                offset=offset)
            buckets.append(bucket)
            entry_row.append(er)
            entry_col.append(ec)
            flat_pos[sel] = pos
            out_pos[rows] = done_rows + np.arange(rows.size)
            offset += rows.size * wb
            done_rows += rows.size
        row_empty = out_pos < 0
        result_row, min_pad, min_valid = _min_stage(row_empty, out_pos, n_s, n_a, done_rows,
                                                    slots=layout == "slots")
        seg = dict.fromkeys(("seg_perm", "seg_cols", "seg_ids", "seg_heights", "seg_weights"))
        if layout == "segments":
            seg, buckets = _segments(en, buckets, flat_pos=flat_pos, out_pos=out_pos,
                                     n_entries=offset, n_s=n_s, unit=unit)
        out_pos[row_empty] = done_rows  # rows without entries: the zero row
        c_entry = flat_pos[en.inverse]
        order = np.argsort(c_entry, kind="stable")

        def cat(xs):
            return np.concatenate(xs).astype(np.int32) if xs else np.zeros(0, np.int32)

        return cls(buckets=tuple(buckets), out_order=jnp.asarray(out_pos, INDEX_DTYPE),
                   contrib_entry=jnp.asarray(c_entry[order], jnp.int32),
                   contrib_height=jnp.asarray(hk[order], INDEX_DTYPE),
                   contrib_weight=jnp.asarray(cw[order], _float()),
                   entry_row=jnp.asarray(cat(entry_row)), entry_col=jnp.asarray(cat(entry_col)),
                   **seg, result_row=jnp.asarray(result_row, INDEX_DTYPE),
                   row_empty=jnp.asarray(row_empty), min_pad=jnp.asarray(min_pad, INDEX_DTYPE),
                   min_valid=min_valid,
                   n_states=int(n_s), n_actions=int(n_a), n_heights=int(n_k),
                   n_entries=int(offset), single_height=bool(en.single), support=support,
                   n_results=int(done_rows), layout=layout)

    # --- sizes ---------------------------------------------------------------------------

    @property
    def n_rows(self) -> int:
        """S * A."""
        return self.n_states * self.n_actions

    def check_probs_support(self, probs) -> None:
        """Concrete probs [K] or [B, K] must put no mass outside ``support`` (ValueError)."""
        p = np.atleast_2d(np.asarray(probs))
        out = ~np.asarray(self.support, bool)
        if np.any(p[:, out] > 0):
            raise ValueError("probs: positive probability on a height outside the operator's "
                             "support (build it with a wider support=)")

    # --- traced use ----------------------------------------------------------------------

    def entry_probs(self, probs, dtype=None):
        """Entry masses [nnz, B] for probs [K] (B = 1) or [B, K]: sum of weight * p_k over
        each entry's contributions (aligned with ``entry_row``/``entry_col``). Traceable."""
        p = jnp.atleast_2d(jnp.asarray(probs))
        dtype = p.dtype if dtype is None else dtype
        vals = self.contrib_weight.astype(dtype)[:, None] * p.T.astype(dtype)[
            self.contrib_height]
        return jax.ops.segment_sum(vals, self.contrib_entry, num_segments=self.n_entries,
                                   indices_are_sorted=True)

    def _bucket_sums(self, values, mass=None, probs=None, extra: int = 0):
        """sum_j P(r, j) V(j, b) for the R rows with entries, in bucket order, then ``extra``
        zero rows: values [S, B] -> [R + extra, B].

        Either ``mass`` [nnz, B'] (:meth:`entry_probs`) or, for a ``single_height`` operator,
        ``probs`` [K, B'] (P = weight * p_k formed per slot); B' = B, or 1 (shared by all B
        problems). The B problems share one pass over the indices: each entry gathers a row of
        B values (B contiguous in memory), which XLA:CPU vectorises (measured per problem on
        the walking table: one sweep of 12 problems 1.9x faster than 12 one-problem sweeps,
        docs/performance.md). Every index is in bounds by construction, so the gathers skip
        XLA's bounds handling (``promise_in_bounds``)."""
        values = jnp.asarray(values)
        dt = values.dtype
        if mass is None:
            if not self.single_height:
                raise ValueError("probs: this operator merges heights; pass mass= "
                                 "(entry_probs) instead")
            pk = jnp.asarray(probs).astype(dt)
        else:
            mass = jnp.asarray(mass).astype(dt)
        if self.layout == "segments":
            if mass is None:
                m = pk.at[self.seg_heights].get(mode=_IN_BOUNDS)
                if self.seg_weights is not None:
                    m = self.seg_weights.astype(dt)[:, None] * m
            else:
                m = mass.at[self.seg_perm].get(mode=_IN_BOUNDS)
            return jax.ops.segment_sum(m * values.at[self.seg_cols].get(mode=_IN_BOUNDS),
                                       self.seg_ids, num_segments=self.n_results + extra,
                                       indices_are_sorted=True)
        if self.layout == "slots":  # padding slots read state S: a zero row
            values = jnp.concatenate([values, jnp.zeros((1, values.shape[1]), dt)])
        outs = []
        for bk in self.buckets:
            acc = None
            for i in range(bk.width):
                if mass is None:
                    if bk.slot_heights and bk.slot_heights[i] >= 0:
                        m = pk[bk.slot_heights[i]][None, :]  # every row has this height here
                    else:
                        m = pk.at[bk.heights[i]].get(mode=_IN_BOUNDS)
                    if bk.weights is not None:
                        m = bk.weights[i].astype(dt)[:, None] * m
                else:
                    start = bk.offset + i * bk.n_rows
                    m = jax.lax.slice_in_dim(mass, start, start + bk.n_rows)
                term = m * values.at[bk.cols[i]].get(mode=_IN_BOUNDS)
                acc = term if acc is None else acc + term
            outs.append(acc)
        if extra or not outs:
            outs.append(jnp.zeros((extra, values.shape[1]), dt))
        return outs[0] if len(outs) == 1 else jnp.concatenate(outs)

    def expected_next(self, values, mass=None, probs=None):
        """sum_j P(r, j) V(j, b) for every row r = s * A + a: values [S, B] -> [S * A, B].

        Either ``mass`` [nnz, B'] (:meth:`entry_probs`; B' = B, or 1 shared by all problems)
        or, for a ``single_height`` operator, ``probs`` [K, B']."""
        res = self._bucket_sums(values, mass=mass, probs=probs, extra=1)
        return res.at[self.out_order].get(mode=_IN_BOUNDS)

    def expected_next_1d(self, values, mass=None, probs=None):
        """:meth:`expected_next` for one problem: values [S], ``mass`` [nnz] or ``probs`` [K]
        -> [S * A] (row r = s * A + a)."""
        return self.expected_next(*_as_columns(values, mass, probs))[:, 0]

    def sweep_constants(self, cost_bar):
        """Per-solve constants of :meth:`sweep_min` for cost_bar [S, A] (one problem) or
        [B, S, A]: ``(cost_rows [R + 1], v_empty [S])`` (with a trailing [B] axis for a
        batch): the cost of every row with entries, in bucket order, then +inf (the min
        stage's padding), and the min over each state's rows without entries of their cost
        (+inf where a state has none)."""
        cb = jnp.asarray(cost_bar)
        one = cb.ndim == 2
        cb = cb[None] if one else cb
        flat = cb.reshape(cb.shape[0], -1).T  # [S * A, B]
        cost_rows = jnp.concatenate([flat.at[self.result_row].get(mode=_IN_BOUNDS),
                                     jnp.full((1, cb.shape[0]), jnp.inf, cb.dtype)])
        empty = jnp.where(self.row_empty[:, None], flat, jnp.inf)
        v_empty = jnp.min(empty.reshape(self.n_states, self.n_actions, -1), axis=1)
        return (cost_rows[:, 0], v_empty[:, 0]) if one else (cost_rows, v_empty)

    def sweep_min(self, values, constants, gamma, mass=None, probs=None):
        """One Bellman sweep's new values V_new = min_a Q(s, a), for values [S] (with
        ``mass`` [nnz] or ``probs`` [K]) or [S, B] (``mass`` [nnz, B'] or ``probs`` [K, B'];
        ``constants`` from :meth:`sweep_constants` of the matching cost_bar), without forming
        Q in (s, a) order: Q is formed for the rows with entries only (bucket order), rows
        without entries contribute their cost, and the min over each state's rows is an
        elementwise min of 1-D gathers, one per row of ``min_pad``, in one fusion (padding
        reads the +inf past the results). Equal to ``backup_1d(...)[0]`` (the same sums; min
        is exact). Measured on the walking table: 3.6 ms against 7.0 ms for a sequence of
        shrinking gathers over states sorted by row count (54 fusions),
        docs/performance.md."""
        cost_rows, v_empty = constants
        one = jnp.ndim(values) == 1
        if one:
            values, mass, probs = _as_columns(values, mass, probs)
            cost_rows, v_empty = cost_rows[:, None], v_empty[:, None]
        if self.layout == "slots":
            # Q of the R rows (no +inf row: min_pad repeats a state's own row, and states
            # without rows are masked by min_valid)
            q = cost_rows[:self.n_results] + gamma * self._bucket_sums(
                values, mass=mass, probs=probs)
            out = None
            for j in range(self.min_pad.shape[0]):
                g = q.at[self.min_pad[j]].get(mode=_IN_BOUNDS)
                out = g if out is None else jnp.minimum(out, g)
            if out is None:
                out = v_empty
            else:
                out = jnp.minimum(v_empty, jnp.where(self.min_valid[:, None], out, jnp.inf))
            return out[:, 0] if one else out
        q = cost_rows + gamma * self._bucket_sums(values, mass=mass, probs=probs, extra=1)
        out = v_empty
        for j in range(self.min_pad.shape[0]):
            out = jnp.minimum(out, q.at[self.min_pad[j]].get(mode=_IN_BOUNDS))
        return out[:, 0] if one else out

    def backup_1d(self, values, cost_bar, gamma, mass=None, probs=None):
        """One Bellman sweep of one problem: Q [S, A] = cost_bar [S, A] + gamma *
        expected next value (values [S]); returns (V_new = min_a Q [S], Q)."""
        ev = self.expected_next_1d(values, mass=mass, probs=probs)
        q = cost_bar + gamma * ev.reshape(self.n_states, self.n_actions)
        return jnp.min(q, axis=1), q

    def q_values(self, values, mass, cost_bar, gamma):
        """Q [S, A, B] = cost_bar [S, A, B] + gamma * expected_next (values [S, B])."""
        ev = self.expected_next(values, mass).reshape(self.n_states, self.n_actions, -1)
        return cost_bar + gamma * ev


class _Entries(NamedTuple):
    """The operator's entries, one per distinct (row, successor) pair, in sorted order."""

    n_entries: int  # E
    inverse: np.ndarray  # entry of each contribution [C]
    single: bool  # one contribution per entry (no two heights share a successor)
    row: np.ndarray  # row (s * A + a) of each entry [E]
    col: np.ndarray  # successor of each entry [E]
    width: np.ndarray  # entries per row [S * A]
    slot: np.ndarray  # each entry's position within its row [E]
    height: np.ndarray | None  # each entry's height index, when single [E]
    weight: np.ndarray | None  # each entry's weight, when single [E]


def _entries(row, col, hk, cw, n_s: int, n_rows: int) -> _Entries:
    """Merge contributions (row, col, height hk, weight cw) [C] into entries. The caller
    drops ``row`` and ``col`` after this (with the merged keys, the build's largest
    temporaries: 8 bytes per contribution each)."""
    uniq, inverse = np.unique(row * n_s + col, return_inverse=True)
    inverse = inverse.ravel()
    n_e = int(uniq.size)
    single = n_e == row.size
    e_row = uniq // n_s
    e_col = (uniq % n_s).astype(np.int32)
    del uniq  # the merged keys: their row and column are all the build reads
    width = np.bincount(e_row, minlength=n_rows)
    starts = np.concatenate([[0], np.cumsum(width)[:-1]])
    slot = np.arange(n_e) - starts[e_row]
    e_h = e_w = None
    if single:  # one contribution per entry: its height and weight, in entry order
        e_h = np.empty(n_e, HEIGHT_DTYPE)
        e_h[inverse] = hk
        e_w = np.empty(n_e)
        e_w[inverse] = cw
    return _Entries(n_entries=n_e, inverse=inverse, single=single, row=e_row, col=e_col,
                    width=width, slot=slot, height=e_h, weight=e_w)


def _choose_layout(layout: str, en: _Entries, unit: bool, sup_h) -> str:
    """The layout ``"auto"`` resolves to (or ``layout``, checked): ``slots`` where unit
    weights with one height per entry pad to at most SLOTS_MAX_PAD x the entries, else
    ``buckets`` up to MAX_UNROLLED_TERMS distinct row widths, else ``padded``."""
    width = en.width
    slots_ok = en.single and unit and en.n_entries > 0
    if layout == "slots" and not slots_ok:
        raise ValueError("layout='slots': needs unit weights with one height per entry (a "
                         "nearest-bin table whose heights never share a successor); use "
                         "'auto'")
    if layout != "auto":
        return layout
    n_nonempty = int(np.count_nonzero(width))
    if slots_ok and sup_h.size * n_nonempty <= SLOTS_MAX_PAD * en.n_entries:
        return "slots"
    n_terms_exact = int(np.unique(width[width > 0]).sum())
    return "buckets" if n_terms_exact <= MAX_UNROLLED_TERMS else "padded"


def _slots_bucket(en: _Entries, sup_h, n_s: int, n_k: int, n_rows: int):
    """The ``slots`` layout's one bucket: rows in (s, a) order, slot i = kept height
    sup_h[i]; a row without a successor at that height points to state n_s, the zero row the
    sweep appends -> (bucket, entry rows, entry columns, entry positions, rows)."""
    rows = np.flatnonzero(en.width > 0)
    nr = rows.size
    local = np.full(n_rows, -1, np.int64)
    local[rows] = np.arange(nr)
    slot_of_h = np.full(n_k, -1, np.int64)
    slot_of_h[sup_h] = np.arange(sup_h.size)
    lin = slot_of_h[en.height.astype(np.int64)] * nr + local[en.row]
    cols = np.full(sup_h.size * nr, n_s, np.int64)
    cols[lin] = en.col
    bucket = Bucket(cols=jnp.asarray(cols.reshape(sup_h.size, nr), col_dtype(n_s + 1)),
                    heights=None, weights=None, offset=0, n_rows=int(nr),
                    width=int(sup_h.size), slot_heights=tuple(int(x) for x in sup_h))
    er = np.full(sup_h.size * nr, -1, np.int32)
    er[lin] = en.row
    return bucket, er, np.where(er >= 0, cols, 0), lin, rows


def _width_bucket(en: _Entries, wb: int, bwidth, *, n_s: int, n_rows: int, unit: bool,
                  padded: bool, offset: int):
    """The bucket of the rows of bucket width ``wb`` (slot-major), starting at entry
    ``offset`` -> (bucket, entry rows, entry columns, entry positions, entries, rows)."""
    width = en.width
    rows = np.flatnonzero((bwidth == wb) & (width > 0))
    nr = rows.size
    local = np.full(n_rows, -1, np.int64)
    local[rows] = np.arange(nr)
    sel = np.flatnonzero(bwidth[en.row] == wb)
    lin = en.slot[sel] * nr + local[en.row[sel]]  # slot-major position in the bucket
    # slots past a row's own width (padded layout) are padding: successor 0, mass 0
    cols = np.zeros(nr * wb, np.int32)
    cols[lin] = en.col[sel]
    heights = weights = None
    slot_h = ()
    if en.single:
        h = np.zeros(nr * wb, HEIGHT_DTYPE)
        h[lin] = en.height[sel]
        h = h.reshape(wb, nr)
        slot_h = tuple(int(hs[0]) if np.all(hs == hs[0]) else -1 for hs in h)
        heights = jnp.asarray(h)
        if not unit or padded:  # a padding slot needs weight 0
            ww = np.zeros(nr * wb)
            ww[lin] = en.weight[sel]
            weights = jnp.asarray(ww.reshape(wb, nr), _float())
    bucket = Bucket(cols=jnp.asarray(cols.reshape(wb, nr), col_dtype(n_s)), heights=heights,
                    weights=weights, offset=offset, n_rows=int(nr), width=wb,
                    slot_heights=slot_h)
    er = np.full(nr * wb, -1, np.int32)
    er[lin] = en.row[sel]
    return bucket, er, cols, offset + lin, sel, rows


def _segments(en: _Entries, buckets: list, *, flat_pos, out_pos, n_entries: int, n_s: int,
              unit: bool):
    """The ``segments`` layout: flat entries sorted by their row's result position -> (the
    ``seg_*`` fields, buckets reduced to their sizes: no unrolled sweep)."""
    f_row = np.concatenate([np.tile(np.flatnonzero(en.width == b.width), b.width)
                            for b in buckets]) if buckets else np.zeros(0, np.int64)
    f_col = np.zeros(n_entries, np.int32)
    f_col[flat_pos] = en.col
    pos = out_pos[f_row]
    order_e = np.argsort(pos, kind="stable")
    seg = dict.fromkeys(("seg_perm", "seg_cols", "seg_ids", "seg_heights", "seg_weights"))
    seg["seg_perm"] = jnp.asarray(order_e, INDEX_DTYPE)
    seg["seg_cols"] = jnp.asarray(f_col[order_e], col_dtype(n_s))
    seg["seg_ids"] = jnp.asarray(pos[order_e], jnp.int32)
    if en.single:
        f_h = np.zeros(n_entries, HEIGHT_DTYPE)
        f_h[flat_pos] = en.height
        seg["seg_heights"] = jnp.asarray(f_h[order_e])
        if not unit:
            f_w = np.zeros(n_entries)
            f_w[flat_pos] = en.weight
            seg["seg_weights"] = jnp.asarray(f_w[order_e], _float())
    return seg, [Bucket(cols=jnp.zeros((0, 0), INDEX_DTYPE), heights=None, weights=None,
                        offset=b.offset, n_rows=b.n_rows, width=b.width) for b in buckets]


def _put(x: np.ndarray):
    """A host array on the default device as is (``jax.device_put``: no conversion program
    is compiled, unlike ``jnp.asarray``)."""
    return jax.device_put(np.asarray(x))


def _check_index(idx, support) -> np.ndarray:
    """Successor indices [S, A, K, V] and ``support`` checked (ValueError); returns the
    support as bool [K]."""
    if idx.ndim != 4 or idx.shape[0] < 1:
        raise ValueError(f"index: expected shape [S, A, K, V], got {idx.shape}")
    if not np.issubdtype(idx.dtype, np.integer):
        raise ValueError(f"index: expected integer state indices, got dtype {idx.dtype}")
    n_s, _, n_k, _ = idx.shape
    if n_k > 127:
        raise ValueError(f"index: at most 127 heights (K), got {n_k}")
    if idx.size and (idx.min() < 0 or idx.max() >= n_s):
        raise ValueError(f"index: state indices must lie in [0, {n_s}) (0 = fall), got "
                         f"{idx.min()}..{idx.max()}")
    sup = np.ones(n_k, bool) if support is None else np.asarray(support, bool)
    if sup.shape != (n_k,):
        raise ValueError(f"support: expected bool [K] = [{n_k}], got {sup.shape}")
    return sup


def _min_stage(row_empty, out_pos, n_s: int, n_a: int, done_rows: int, slots: bool):
    """The sweep's min stage: ``(result_row [R], min_pad [M, S], min_valid [S] or None)``
    (int64 / bool NumPy; see :class:`TransitionOperator`). Row j of min_pad holds the result
    position of each state's j-th non-empty row, padded with ``done_rows`` (the sweep's +inf
    element past the results) or, in the slots layout, with the state's first row."""
    result_row = np.empty(done_rows, np.int64)
    result_row[out_pos[~row_empty]] = np.flatnonzero(~row_empty)
    counts = (~row_empty).reshape(n_s, n_a).sum(axis=1)
    ne_s, ne_a = np.nonzero(~row_empty.reshape(n_s, n_a))  # sorted by state, then action
    j_of = np.arange(ne_s.size) - np.concatenate([[0], np.cumsum(counts)[:-1]])[ne_s]
    n_max = int(counts.max()) if counts.size else 0
    min_pad = np.full((n_max, n_s), done_rows, np.int64)
    min_valid = None
    if slots:
        # no +inf row past the results (it would cost a copy of them every sweep): a
        # state's padding repeats its first row (neutral for the min), and states
        # without rows are masked (min_valid)
        has = counts > 0
        first = np.zeros(n_s, np.int64)
        u_s, u_i = np.unique(ne_s, return_index=True)
        first[u_s] = out_pos[ne_s[u_i] * n_a + ne_a[u_i]]
        min_pad[:] = np.where(has, first, 0)[None, :]
        min_valid = jnp.asarray(has)
    min_pad[j_of, ne_s] = out_pos[ne_s * n_a + ne_a]
    return result_row, min_pad, min_valid


def _as_columns(values, mass, probs):
    """One problem's values [S], mass [nnz] / probs [K] as the [.., 1] columns of a batch."""
    return (jnp.asarray(values)[:, None], None if mass is None else jnp.asarray(mass)[:, None],
            None if probs is None else jnp.asarray(probs)[:, None])


LAYOUTS = ("auto", "slots", "buckets", "padded", "segments")
"""Sweep layouts of :class:`TransitionOperator` (see ``from_successors``)."""
SLOTS_MAX_PAD = 1.5
"""``layout="auto"`` picks ``"slots"`` when the operator qualifies (unit weights, one height per
entry) and its K x R slots hold at most this many times the entries (1.26 on the walking
table, where it measured 1.7-1.8x faster per sweep of 12 problems than the buckets; wider
padding was not measured)."""
MAX_UNROLLED_TERMS = 1024
"""``layout="auto"`` unrolls at most this many slot terms (sum of the distinct row widths; 153
for a 17-height table); wider operators (interpolated: rows of up to 5 K entries) use the
padded layout, whose few width classes keep the unrolled terms bounded."""
EXACT_WIDTHS = 8
"""Padded layout: rows of up to this many entries keep their own bucket width."""
PAD_RATIO = 1.25
"""Padded layout: wider rows are padded up to the next width class, the classes growing by
this ratio (at most 25 % padding per row; 461 unrolled terms for rows of up to 85 entries)."""


def width_classes(width) -> np.ndarray:
    """The padded layout's bucket width for each row width (int array -> int array): the width
    itself up to :data:`EXACT_WIDTHS`, else the smallest class ``ceil(EXACT_WIDTHS *
    PAD_RATIO^n)`` >= it, capped at the widest row (whose class is its own width)."""
    width = np.asarray(width, np.int64)
    top = int(width.max()) if width.size else 0
    classes = list(range(1, min(EXACT_WIDTHS, top) + 1))
    c = float(EXACT_WIDTHS)
    while classes and classes[-1] < top:
        c *= PAD_RATIO
        classes.append(min(int(np.ceil(c)), top))
    classes = np.unique(np.asarray(classes, np.int64))
    out = np.zeros_like(width)
    pos = width > 0
    out[pos] = classes[np.searchsorted(classes, width[pos])]
    return out


_IN_BOUNDS = "promise_in_bounds"
"""Gather mode of the sweep: every index is in bounds by construction."""
INDEX_DTYPE = jnp.uint32
"""Dtype of the sweep's gather indices (successor states, result positions, orders). Unsigned,
because ``jnp`` indexing wraps negative indices of a signed dtype (a compare and select per
element fused into every gather): measured 2.6x faster on the walking table's largest bucket
(5.9 M entries, 13.9 -> 5.4 ms, docs/performance.md)."""
HEIGHT_DTYPE = np.uint8
COL16_MAX_STATES = 2**16


def col_dtype(n_states: int):
    """Dtype of the successor-state indices (``Bucket.cols``, ``seg_cols``): uint16 for at
    most :data:`COL16_MAX_STATES` states (Table 5.1's 25,651), else uint32. Half the index
    stream of a sweep: measured 1.9x per problem on the walking table's largest bucket in a
    12-problem sweep (3.6 -> 1.9 ms, one core, docs/performance.md)."""
    return jnp.uint16 if n_states <= COL16_MAX_STATES else jnp.uint32
"""Dtype of the per-entry height index of single-height operators (K <= 127 heights)."""


def _float():
    return jnp.float64 if jax.config.jax_enable_x64 else jnp.float32


# --- one operator per table (in-memory cache) -----------------------------------------------

OPERATOR_CACHE_SIZE = 2
"""Operators :func:`table_operator` keeps (least recently used dropped first): about 0.2 GB
each on the 25,651 x 54 x 17 walking table."""
_OPERATORS: collections.OrderedDict = collections.OrderedDict()
_DIGESTS: dict = {}  # id(jax array) -> (weakref to it, digest): jax arrays are immutable
_LOCK = threading.Lock()


def successor_digest(next_index) -> str:
    """Content digest (BLAKE2b of dtype, shape and bytes) of a successor array
    ``next_index [S, A, K]``. A JAX array's digest is computed once per array object (JAX
    arrays are immutable); a NumPy array's on every call (it may have been modified)."""
    if isinstance(next_index, jax.Array):
        hit = _DIGESTS.get(id(next_index))
        if hit is not None and hit[0]() is next_index:
            return hit[1]
    a = np.ascontiguousarray(np.asarray(next_index))
    h = hashlib.blake2b(f"{a.dtype.str}:{a.shape}".encode(), digest_size=20)
    h.update(memoryview(a).cast("B"))
    digest = h.hexdigest()
    if isinstance(next_index, jax.Array):
        key = id(next_index)
        _DIGESTS[key] = (weakref.ref(next_index, lambda _r, k=key: _DIGESTS.pop(k, None)),
                         digest)
    return digest


def table_operator(table, support=None, layout: str = "auto") -> TransitionOperator:
    """:meth:`TransitionOperator.from_table` of ``table``, built once: the last
    :data:`OPERATOR_CACHE_SIZE` operators are kept, keyed by :func:`successor_digest` of
    ``table.next_index``, ``support`` (bool [K]; None = every height) and ``layout``. The
    operator returned is the one ``from_table`` builds (identical arrays), so results do not
    depend on whether it came from the cache."""
    if isinstance(table.next_index, jax.core.Tracer):
        raise ValueError("table: must be concrete (build the TransitionOperator outside "
                         "jit/vmap and pass operator=)")
    n_k = int(np.shape(table.next_index)[-1])
    sup = (True,) * n_k if support is None else tuple(bool(x) for x in np.asarray(support))
    key = (successor_digest(table.next_index), sup, layout)
    with _LOCK:
        op = _OPERATORS.get(key)
        if op is not None:
            _OPERATORS.move_to_end(key)
            return op
    # built eagerly even when called inside jit/vmap (the table is concrete): a traced
    # build would put the trace's tracers in the cache, and the next caller would get them
    with jax.ensure_compile_time_eval():
        op = TransitionOperator.from_table(table, support=None if support is None else sup,
                                           layout=layout)
    with _LOCK:
        _OPERATORS[key] = op
        _OPERATORS.move_to_end(key)
        while len(_OPERATORS) > OPERATOR_CACHE_SIZE:
            _OPERATORS.popitem(last=False)
    return op


def clear_operator_cache() -> None:
    """Drop every operator :func:`table_operator` keeps."""
    with _LOCK:
        _OPERATORS.clear()


__all__ = ["Bucket", "LAYOUTS", "OPERATOR_CACHE_SIZE", "TransitionOperator",
           "clear_operator_cache", "successor_digest", "table_operator", "width_classes"]
