"""The step-to-step transfer function: Poincaré state + action + K terrain heights -> outcome.

One pure function, written for one example (state, action) and K heights at once: the swing
does not depend on the terrain height, so a single simulated swing serves every height; each
height records its own crossing. Batch it with ``jax.vmap`` at the call site (over states,
stacked actions or stacked params).
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from compassgait import status as st
from compassgait._validate import concrete, require_finite
from compassgait.control.base import Controller, check_controller
from compassgait.model.appendix import GOA_VARIANTS, energy_window_samples, octave_ke, octave_pe
from compassgait.model.dynamics import Trig, dynamics_from_trig, trig
from compassgait.model.impact import impact
from compassgait.model.kinematics import check_states, joint_state_unchecked, section_state
from compassgait.model.params import ModelParams
from compassgait.terrain import check_heights

CONVERGENCE_ANGLE_TOL_RAD = np.deg2rad(1.0)
"""|alpha - alpha_des| below which the controller counts as converged (digest §4)."""
CONVERGENCE_RATE_TOL_RADPS = np.deg2rad(5.0)
"""|alpha_dot| below which the controller counts as converged (digest §4)."""
MAX_JOINT_RATE_RADPS = 100.0
"""Physical bound on |theta1_dot| and |theta2_dot| at a crossing [rad/s]: 100 rad/s moves the
foot of a 1 m leg at 100 m/s. The thesis's grid spans |X3| <= 2.4 rad/s and |X4| <= 0.35 rad/s,
and walking crossings stay below ~10 rad/s; a faster crossing is a numerical blow-up (e.g. an
absurd gain), reported as ``status.OVERSPEED``."""
FOOT_PENETRATION_TOL_M = 0.1
"""How far [m] the swing foot may be below min(0, height) ahead of the scuff zone before the
crossing (the thesis assumes leg retraction, so a rigid swing foot passes a little below the
ground; measured on walking steps in docs/model.md). Deeper is ``status.FOOT_BELOW_TERRAIN``."""


class SwingOutcome(eqx.Module):
    """Per-height outcome of one swing. Shapes: K = number of terrain heights.

    status [K] int32: :mod:`compassgait.status` code of each height (CROSSED = success).
    next_state [K, 4]: Poincaré state at the crossing sample (zeros where not crossed).
    fallen [K]: ``status != CROSSED`` (no crossing within max_step_time, the hip at/below the
        terrain first, a non-physical input or a non-physical outcome).
    distance [K]: next X2 [m] (0 where fallen).
    duration [K]: time to the crossing [s]; where fallen, time until the fall was detected.
    hip_work [K]: positive + |negative| hip work up to the crossing (or fall) [J]; 0 where the
        outcome is non-physical (status codes 4-7), so energies stay finite.
    crossing_updates [K]: integration updates from the post-impact state (-1 where fallen).
    max_backward_rate [K]: largest stance rate theta1_dot [rad/s] up to the crossing
        (positive = backward; negative means the walker always moved forward); 0 if not finite.
    convergence_height: swing-foot height [m] at the first sample with |alpha - alpha_des|
        < 1 deg and |alpha_dot| < 5 deg/s, integrating on as if no collision. If it never
        converges before the hip reaches the lowest terrain height or the time limit,
        -leg_length (finite sentinel, far below any terrain). ``None`` when not tracked.
    updates: integration updates actually run (for throughput accounting).
    """

    next_state: jnp.ndarray
    fallen: jnp.ndarray
    distance: jnp.ndarray
    duration: jnp.ndarray
    hip_work: jnp.ndarray
    crossing_updates: jnp.ndarray
    max_backward_rate: jnp.ndarray
    convergence_height: jnp.ndarray | None
    updates: jnp.ndarray
    status: jnp.ndarray


class StepOutcome(eqx.Module):
    """Outcome of :func:`step` for K terrain heights (see :class:`SwingOutcome` for fields).

    status [K] int32: :mod:`compassgait.status` code per height; ``fallen = status != CROSSED``.
    energy [K] = impulse_energy + hip_work [J] (digest §2), 0 where the status is a
    non-physical input or outcome (see :func:`step_energy`); impulse_energy and collision_loss
    are scalars [J] as computed (diagnostics, not clamped); physical says whether the input state
    was physical (non-physical states get ``status = NONPHYSICAL_INPUT`` for every height).
    """

    next_state: jnp.ndarray
    fallen: jnp.ndarray
    distance: jnp.ndarray
    duration: jnp.ndarray
    energy: jnp.ndarray
    crossing_updates: jnp.ndarray
    max_backward_rate: jnp.ndarray
    convergence_height: jnp.ndarray | None
    impulse_energy: jnp.ndarray
    collision_loss: jnp.ndarray
    physical: jnp.ndarray
    updates: jnp.ndarray
    status: jnp.ndarray


class SwingCarry(eqx.Module):
    """Loop carry of one example's swing (K = number of terrain heights, S = K + 2 slots).

    Scalars unless a shape is given; angles [rad], rates [rad/s], heights [m], work [J].

    n: integration updates run so far (int32). q [4]: joint state after them.
    trig: trigonometric terms of ``q`` (reused by the next update).
    y_prev: swing-foot height [m] at the previous sample (downward-crossing test).
    e_pos, e_neg: positive and negative hip work so far [J] (e_neg <= 0).
    vmax: largest stance rate theta1_dot so far [rad/s].
    valid: the input state was physical (False: every height is NONPHYSICAL_INPUT).
    resolved_bits, crossed_bits, below_bits [W] (uint32, W = ceil(K / 32); bit k % 32 of word
        k // 32 is height k): the height's outcome is fixed (crossed or hip down); crossed;
        before its event, the swing foot was ahead of the scuff zone and more than
        FOOT_PENETRATION_TOL_M below min(0, height). The properties ``resolved``, ``crossed``
        and ``below`` unpack them to bool [K]. Bit masks keep every per-height test of an
        update a few operations on the lane's words (measured: as bool [K] arrays these tests
        took about 60 % of a pooled update, XLA:CPU vectorising [lanes, K] poorly).
    lift_n: first sample index (0 = post-impact) with a negative stance-foot normal force,
        ``max_updates + 1`` if none yet or not checked (``ModelParams.check_liftoff``; int32).
    ev_bits [S, W]: per slot, the heights resolved at that event (uint32 masks). Heights
        resolved in the same update share one slot, so an update writes one slot. Slots
        0..K-1: event updates; slot K: the initial sample (heights resolved before the first
        update); slot K+1: discarded writes. n_slots: slots used (int32). The property
        ``slot`` [K] gives each height's slot (K + 1 while unresolved).
    ev_n [S], ev_q [S, 4], ev_work [S], ev_vback [S]: per slot, the update count, joint state,
        hip work (e_pos - e_neg) and vmax at the event.
    conv_over: the convergence search is over. conv_n: update at which it ended (int32).
    h_c: convergence height [m] (-leg_length until found).
    ev_q_prev [S, 4]: per slot, the joint state one update before the event (only with the
        appendix's ``output_sample_early`` switch or ``"goa"`` variant, else ``None``).
    cross_bits [2, W]: the heights crossed downward at least once and at least twice over the
        whole window (only with ``recross_falls``, uint32 masks, else ``None``; the property
        ``n_cross`` [K] is the count, saturated at 2).
    var: the appendix ``"get_energy"``/``"goa"`` variants' records (:class:`VariantCarry`), else
        ``None``.
    """

    n: jnp.ndarray
    q: jnp.ndarray
    trig: Trig
    y_prev: jnp.ndarray
    e_pos: jnp.ndarray
    e_neg: jnp.ndarray
    vmax: jnp.ndarray
    valid: jnp.ndarray
    resolved_bits: jnp.ndarray
    crossed_bits: jnp.ndarray
    below_bits: jnp.ndarray
    lift_n: jnp.ndarray
    ev_bits: jnp.ndarray
    n_slots: jnp.ndarray
    ev_n: jnp.ndarray
    ev_q: jnp.ndarray
    ev_work: jnp.ndarray
    ev_vback: jnp.ndarray
    conv_over: jnp.ndarray
    conv_n: jnp.ndarray
    h_c: jnp.ndarray
    ev_q_prev: jnp.ndarray | None = None
    cross_bits: jnp.ndarray | None = None
    var: VariantCarry | None = None

    @property
    def n_heights(self) -> int:
        """K (static: the slot arrays hold K + 2 slots)."""
        return self.ev_n.shape[-1] - 2

    @property
    def resolved(self):
        """bool [K]: the height's outcome is fixed."""
        return unpack_bits(self.resolved_bits, self.n_heights)

    @property
    def crossed(self):
        """bool [K]: the height was crossed."""
        return unpack_bits(self.crossed_bits, self.n_heights)

    @property
    def below(self):
        """bool [K]: the foot went below the terrain ahead of the scuff zone before the event."""
        return unpack_bits(self.below_bits, self.n_heights)

    @property
    def n_cross(self):
        """int32 [K]: downward crossings over the window, saturated at 2 (``recross_falls``
        only; else ``None``)."""
        if self.cross_bits is None:
            return None
        k = self.n_heights
        return (unpack_bits(self.cross_bits[..., 0, :], k).astype(jnp.int32)
                + unpack_bits(self.cross_bits[..., 1, :], k).astype(jnp.int32))

    @property
    def slot(self):
        """int32 [K]: each height's event slot (K: resolved at the start; K + 1: unresolved)."""
        k = self.n_heights
        bits = unpack_bits(self.ev_bits[..., :k + 1, :], k)  # [K + 1 slots, K heights]
        slot_ids = jnp.arange(k + 1, dtype=jnp.int32)[:, None]
        # each resolved height is in exactly one slot's mask (an event resolves it once)
        in_slot = jnp.sum(jnp.where(bits, slot_ids, 0), axis=-2, dtype=jnp.int32)
        return jnp.where(self.resolved, in_slot, k + 1).astype(jnp.int32)


WORD_BITS = 32
"""Heights per uint32 mask word."""


def n_words(k: int) -> int:
    """Mask words W for K heights."""
    return -(-int(k) // WORD_BITS)


def unpack_bits(bits, k: int):
    """uint32 masks [..., W] -> bool [..., K] (bit k % 32 of word k // 32 is height k)."""
    idx = np.arange(k)
    words = bits[..., idx // WORD_BITS]
    return ((words >> jnp.asarray(idx % WORD_BITS, jnp.uint32)) & jnp.uint32(1)).astype(bool)


def pack_tests(test, heights):
    """uint32 masks [W]: bit k set where ``test(heights[k])`` (a scalar bool) holds.

    Unrolled over the K heights, so under ``vmap`` every test is one vector operation over
    the lanes (no [lanes, K] arrays)."""
    k = heights.shape[-1]
    words = []
    for w in range(n_words(k)):
        m = jnp.zeros(jnp.shape(heights)[:-1], jnp.uint32)
        for j in range(w * WORD_BITS, min(k, (w + 1) * WORD_BITS)):
            m = m | jnp.where(test(heights[..., j]), jnp.uint32(1 << (j % WORD_BITS)),
                              jnp.uint32(0))
        words.append(m)
    return jnp.stack(words, axis=-1)


def all_bits(k: int):
    """uint32 [W]: the masks with every one of the K heights set."""
    full = [(1 << min(WORD_BITS, k - w * WORD_BITS)) - 1 for w in range(n_words(k))]
    return jnp.asarray(np.asarray(full, np.uint64).astype(np.uint32))


def _count_crossings(bits, new):
    """[2, W] masks (crossed at least once, at least twice) after the crossings ``new`` [W]."""
    return jnp.stack([bits[0] | new, bits[1] | (bits[0] & new)])


def _mask_if(flag, k: int):
    """uint32 [W]: every height's bit where the scalar ``flag`` holds, else none."""
    return jnp.where(flag, all_bits(k), jnp.uint32(0))


class VariantCarry(eqx.Module):
    """Records of the appendix variants ``"get_energy"`` and ``"goa"`` (one example; K heights,
    S = K + 2 event slots as in :class:`SwingCarry`).

    Sample j = updates + 1 (sample 1 = post-impact). W = the energy window's samples
    (:func:`compassgait.model.appendix.energy_window_samples`). Energies [J] as
    ``EnergyComputationOneStep.m`` (``octave_pe``/``octave_ke``), E_j = PE_j - PE_1 + KE_j.
    Only the records the variant's outputs read are kept (the others are ``None``).

    Both: pe1: PE_1. e_cur: E at the current sample. e_cum: sum |E_j - E_{j-1}| up to the
    current sample (plain samples; samples W-1 and W get the appendix's rate quirk in finalize).
    snap_cum, snap_e: e_cum and E at sample W-2. q_a, q_b: joint states at samples W-1 and W.
    ``"get_energy"`` only: e_lim (int32): min(W, smallest (c - 1) K + r over first crossings so
    far); e_cum_lim: e_cum at sample min(e_lim, W-2) so far. GOA variants only: snap_vmax: the
    largest theta1_dot at sample W-2; ev_e_cum [S], ev_y_min [S]: per event slot, e_cum at the
    event and the lowest swing-foot height over the samples before it (a crossed height's slot
    is its first crossing); conv_j (int32): first sample <= W-1 whose controller error meets
    GOA's thresholds (W + 1 if none yet); y_conv: the swing-foot height there; y_min: lowest
    swing-foot height so far.
    """

    pe1: jnp.ndarray
    e_cur: jnp.ndarray
    e_cum: jnp.ndarray
    snap_cum: jnp.ndarray
    snap_e: jnp.ndarray
    q_a: jnp.ndarray
    q_b: jnp.ndarray
    snap_vmax: jnp.ndarray | None = None
    e_lim: jnp.ndarray | None = None
    e_cum_lim: jnp.ndarray | None = None
    ev_e_cum: jnp.ndarray | None = None
    ev_y_min: jnp.ndarray | None = None
    conv_j: jnp.ndarray | None = None
    y_conv: jnp.ndarray | None = None
    y_min: jnp.ndarray | None = None


def _goa_converged(action: Controller, q):
    """``StepToStepGOA.m``'s meet_threshold_vec at joint state q, in its degrees:
    |angle_des + interleg_angle| < 1 and |interleg_velocity| < 5."""
    deg = 180 / jnp.pi
    return ((jnp.abs(action.alpha_des * deg + (jnp.pi - q[1]) * deg) < 1.0)
            & (jnp.abs(q[3] * deg) < 5.0))


def _variant_init(params: ModelParams, q_post, t0: Trig, action: Controller, foot_y, k: int):
    w = energy_window_samples(params)
    dtype = q_post.dtype
    pe1 = octave_pe(params, t0)
    e1 = (pe1 - pe1) + octave_ke(params, t0, q_post[2:])
    zero = jnp.zeros((), dtype)
    v = VariantCarry(pe1=pe1, e_cur=e1, e_cum=zero, snap_cum=zero, snap_e=e1, q_a=q_post,
                     q_b=q_post)
    if params.mechanics.variant not in GOA_VARIANTS:  # "get_energy"
        return eqx.tree_at(lambda v: (v.e_lim, v.e_cum_lim), v,
                           (jnp.asarray(w, jnp.int32), zero), is_leaf=lambda x: x is None)
    conv = _goa_converged(action, q_post) & (1 <= w - 1)
    return eqx.tree_at(
        lambda v: (v.snap_vmax, v.ev_e_cum, v.ev_y_min, v.conv_j, v.y_conv, v.y_min), v,
        (q_post[2], jnp.zeros(k + 2, dtype), jnp.zeros(k + 2, dtype),
         jnp.where(conv, 1, w + 1).astype(jnp.int32),
         jnp.where(conv, foot_y, 0.0).astype(dtype), foot_y.astype(dtype)),
        is_leaf=lambda x: x is None)


def _variant_update(params: ModelParams, action: Controller, v: VariantCarry, active, j, q_new,
                    t_new: Trig, foot_y, cross, vmax_prev, write):
    """Advance the variant records to sample j (= updates + 1) at joint state q_new; ``write``:
    the event slot this update writes (K + 1: none)."""
    w = energy_window_samples(params)
    k = cross.shape[0]
    e = (octave_pe(params, t_new) - v.pe1) + octave_ke(params, t_new, q_new[2:])
    e_cum = v.e_cum + jnp.where(active, jnp.abs(e - v.e_cur), 0.0)
    at_snap = active & (j == w - 2)
    new = dict(
        e_cur=jnp.where(active, e, v.e_cur), e_cum=e_cum,
        snap_cum=jnp.where(at_snap, e_cum, v.snap_cum), snap_e=jnp.where(at_snap, e, v.snap_e),
        q_a=jnp.where(active & (j == w - 1), q_new, v.q_a),
        q_b=jnp.where(active & (j == w), q_new, v.q_b))
    if params.mechanics.variant not in GOA_VARIANTS:  # "get_energy"
        # final_index(1) = smallest (c - 1) K + r of a first crossing (rows 1-based)
        lin = jnp.where(cross, (j - 1) * k + jnp.arange(1, k + 1), w).astype(jnp.int32)
        e_lim = jnp.where(active, jnp.minimum(v.e_lim, jnp.min(lin)), v.e_lim)
        new.update(e_lim=e_lim,
                   e_cum_lim=jnp.where(active & (j <= jnp.minimum(e_lim, w - 2)), e_cum,
                                       v.e_cum_lim))
    else:
        conv = active & _goa_converged(action, q_new) & (j <= w - 1) & (v.conv_j > w)
        new.update(
            snap_vmax=jnp.where(at_snap, jnp.maximum(vmax_prev, q_new[2]), v.snap_vmax),
            # a crossing is an event: its slot keeps e_cum and the lowest foot height before it
            ev_e_cum=v.ev_e_cum.at[write].set(e_cum), ev_y_min=v.ev_y_min.at[write].set(v.y_min),
            conv_j=jnp.where(conv, j, v.conv_j).astype(jnp.int32),
            y_conv=jnp.where(conv, foot_y, v.y_conv),
            y_min=jnp.where(active, jnp.minimum(v.y_min, foot_y), v.y_min))
    return eqx.tree_at(lambda v: tuple(getattr(v, f) for f in new), v, tuple(new.values()),
                       is_leaf=lambda x: x is None)


def _variant_window_sums(params: ModelParams, v: VariantCarry):
    """(A(W-1), A(W)): sum |dE| over samples 1..W-1 and 1..W with ``BipedOneStepEOM.m``'s last
    two samples (sample W-1 holds sample W's rates, sample W zero rates)."""
    ta, tb = trig(v.q_a), trig(v.q_b)
    e_a = (octave_pe(params, ta) - v.pe1) + octave_ke(params, ta, v.q_b[2:])
    e_b = (octave_pe(params, tb) - v.pe1) + octave_ke(params, tb, jnp.zeros(2, v.q_b.dtype))
    a1 = v.snap_cum + jnp.abs(e_a - v.snap_e)
    return a1, a1 + jnp.abs(e_b - e_a)


def _advance(params: ModelParams, q, t: Trig, tau):
    """One integration update of length dt with the torque held (zero-order hold): q_next [4].

    ``t`` holds the trigonometric terms of ``q`` (reused from the previous update's probes).
    """
    return _advance_acc(params, q, t, tau)[0]


def _advance_acc(params: ModelParams, q, t: Trig, tau):
    """:func:`_advance` that also returns the accelerations at ``q`` [2]."""
    dt = params.dt
    if params.integrator == "semi_implicit_euler":
        acc = dynamics_from_trig(params, t, q[2:], tau)
        w = q[2:] + acc * dt
        th = q[:2] + w * dt
        return jnp.concatenate([th, w]), acc

    def f(s, ts):
        return jnp.concatenate([s[2:], dynamics_from_trig(params, ts, s[2:], tau)])

    k1 = f(q, t)
    s2 = q + 0.5 * dt * k1
    k2 = f(s2, trig(s2))
    s3 = q + 0.5 * dt * k2
    k3 = f(s3, trig(s3))
    s4 = q + dt * k3
    k4 = f(s4, trig(s4))
    return q + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4), k1[2:]


def stance_normal_force(params: ModelParams, q, t: Trig, acc):
    """Ground normal force on the stance foot [N] (ramp-normal; negative = the foot would lift).

    From Newton's law for the three point masses (stance-leg mass at L - b from the foot, hip at
    L, swing-leg mass at b from the hip): N = M g cos(slope) + sum_i m_i a_i,y, with a_i,y the
    ramp-normal acceleration of mass i at joint state q [4] with accelerations acc [2].
    """
    m, mh, L, b = params.leg_mass, params.hip_mass, params.leg_length, params.leg_com
    w1, w12 = q[2], q[2] + q[3]
    a1, a12 = acc[0], acc[0] + acc[1]
    lever = m * (L - b) + mh * L + m * L
    may = lever * (t.c1 * a1 - t.s1 * w1**2) + m * b * (t.c12 * a12 - t.s12 * w12**2)
    return (2 * m + mh) * params.gravity * jnp.cos(params.slope) + may


def _probes(params: ModelParams, action: Controller, q, t: Trig):
    """(foot x, foot y, hip height, controller converged) of joint state q."""
    L = params.leg_length
    foot_x = L * (t.c1 + t.c12)
    foot_y = L * (t.s1 + t.s12)
    hip_y = L * t.s1
    alpha = q[1] - jnp.pi
    converged = ((jnp.abs(alpha - action.alpha_des) < CONVERGENCE_ANGLE_TOL_RAD)
                 & (jnp.abs(q[3]) < CONVERGENCE_RATE_TOL_RADPS))
    return foot_x, foot_y, hip_y, converged


def swing_init(params: ModelParams, q_post, action: Controller, heights, valid=True) -> SwingCarry:
    """Initial swing carry for one example (post-impact joint state q_post [4], heights [K])."""
    heights = jnp.asarray(heights)
    valid = jnp.asarray(valid, dtype=bool)
    dtype = q_post.dtype
    k = heights.shape[0]
    t0 = trig(q_post)
    _, foot_y, hip_y, conv = _probes(params, action, q_post, t0)
    mech = params.mechanics
    w = n_words(k)
    hip0 = (jnp.zeros(w, jnp.uint32) if mech.hip_check_off
            else pack_tests(lambda h: hip_y <= h, heights))
    dead0 = hip0 | _mask_if(~valid, k)
    return SwingCarry(
        n=jnp.zeros((), jnp.int32), q=q_post, trig=t0, y_prev=foot_y,
        e_pos=jnp.zeros((), dtype), e_neg=jnp.zeros((), dtype), vmax=q_post[2],
        valid=valid, resolved_bits=dead0, crossed_bits=jnp.zeros(w, jnp.uint32),
        below_bits=jnp.zeros(w, jnp.uint32),
        lift_n=jnp.asarray(params.max_updates + 1, jnp.int32),
        ev_bits=jnp.zeros((k + 2, w), jnp.uint32).at[k].set(dead0),
        n_slots=jnp.zeros((), jnp.int32),
        ev_n=jnp.zeros(k + 2, jnp.int32),
        ev_q=jnp.zeros((k + 2, 4), dtype).at[k].set(q_post),
        ev_work=jnp.zeros(k + 2, dtype),
        ev_vback=jnp.zeros(k + 2, dtype).at[k].set(q_post[2]),
        conv_over=conv | (hip_y <= jnp.min(heights)) | ~valid,
        conv_n=jnp.zeros((), jnp.int32),
        h_c=jnp.where(conv & valid, foot_y, -params.leg_length).astype(dtype),
        ev_q_prev=(jnp.zeros((k + 2, 4), dtype).at[k].set(q_post)
                   if mech.output_sample_early or mech.variant == "goa" else None),
        cross_bits=jnp.zeros((2, w), jnp.uint32) if mech.recross_falls else None,
        var=(_variant_init(params, q_post, t0, action, foot_y, k)
             if mech.variant != "table" else None),
    )


def swing_pending(params: ModelParams, c: SwingCarry, track_convergence: bool = True):
    """Whether the example still needs integration updates (some height unresolved, or the
    convergence height not yet found when tracked) and has time left."""
    if params.mechanics.recross_falls or params.mechanics.variant != "table":
        return c.n < params.max_updates  # every crossing / the whole window counts
    pending = jnp.any(c.resolved_bits != all_bits(c.n_heights))
    if track_convergence:
        pending = pending | ~c.conv_over
    return pending & (c.n < params.max_updates)


def swing_update(params: ModelParams, action: Controller, heights, c: SwingCarry,
                 active=True) -> SwingCarry:
    """One integration update of one example's swing; ``active=False`` leaves it unchanged."""
    heights = jnp.asarray(heights)
    active = jnp.asarray(active, dtype=bool)
    q = c.q
    # the controller's torque at the update's start (zero-order hold over dt); t = the time
    # since the swing began (unused by Action, whose torque is control_torque's)
    tau = action.torque(q[1] - jnp.pi, q[3], c.n.astype(q.dtype) * params.dt)
    q_adv, acc = _advance_acc(params, q, c.trig, tau)
    q_new = jnp.where(active, q_adv, q)
    t_new = trig(q_new)
    work = jnp.where(active, tau * (q_new[1] - q[1]), 0.0)
    e_pos = c.e_pos + jnp.maximum(work, 0.0)
    e_neg = c.e_neg + jnp.minimum(work, 0.0)
    vmax = jnp.maximum(c.vmax, q_new[2])
    n = c.n + active.astype(jnp.int32)
    foot_x, foot_y, hip_y, conv = _probes(params, action, q_new, t_new)
    mech = params.mechanics
    k = heights.shape[0]
    # per-height tests as bit masks [W] (see SwingCarry): the same boolean algebra as on
    # bool [K] arrays, bit by bit
    hip_test = (jnp.zeros_like(c.resolved_bits) if mech.hip_check_off
                else pack_tests(lambda h: hip_y <= h, heights))
    foot_test = pack_tests(lambda h: (foot_y <= h) & (h < c.y_prev), heights)
    below_test = pack_tests(lambda h: foot_y < jnp.minimum(h, 0.0) - FOOT_PENETRATION_TOL_M,
                            heights)
    # computed once: XLA would otherwise fuse the K-fold tests into each consumer (measured:
    # six copies per update), and XLA:CPU drops optimization barriers before fusion. A
    # scatter's output is materialised, so the tests go through one (index 0, which XLA
    # cannot prove, so it keeps the scatter).
    zero = jnp.minimum(c.n_slots, 0)
    tests = jnp.zeros((1, 3) + hip_test.shape, jnp.uint32).at[zero].set(
        jnp.stack([hip_test, foot_test, below_test]), mode="promise_in_bounds")[0]
    hip_test, foot_test, below_test = tests[0], tests[1], tests[2]
    open_ = ~c.resolved_bits & _mask_if(active, k)
    dead = open_ & hip_test
    ahead = _mask_if(foot_x > params.scuff_clearance, k)
    downward = foot_test & ahead
    cross = open_ & ~dead & downward
    event = dead | cross
    below = c.below_bits | (open_ & ~event & ahead & below_test)
    if params.check_liftoff:
        lifting = active & (stance_normal_force(params, q, c.trig, acc) < 0)
        lift_n = jnp.where(lifting & (c.lift_n > c.n), c.n, c.lift_n)
    else:
        lift_n = c.lift_n
    any_event = jnp.any(event != 0)
    write = jnp.where(any_event, c.n_slots, k + 1)
    conv_now = ~c.conv_over & conv & active
    conv_over = c.conv_over | (active & (conv | (hip_y <= jnp.min(heights))))
    cross_k = unpack_bits(cross, k) if mech.variant != "table" else None
    return SwingCarry(
        n=n, q=q_new, trig=t_new, y_prev=jnp.where(active, foot_y, c.y_prev),
        e_pos=e_pos, e_neg=e_neg, vmax=vmax, valid=c.valid,
        resolved_bits=c.resolved_bits | event, crossed_bits=c.crossed_bits | cross,
        below_bits=below, lift_n=lift_n, ev_bits=c.ev_bits.at[write].set(event),
        n_slots=c.n_slots + any_event.astype(jnp.int32),
        ev_n=c.ev_n.at[write].set(n),
        ev_q=c.ev_q.at[write].set(q_new),
        ev_work=c.ev_work.at[write].set(e_pos - e_neg),
        ev_vback=c.ev_vback.at[write].set(vmax),
        conv_over=conv_over,
        conv_n=jnp.where(conv_over & ~c.conv_over, n, c.conv_n),
        h_c=jnp.where(conv_now, foot_y, c.h_c),
        ev_q_prev=(c.ev_q_prev.at[write].set(q)
                   if mech.output_sample_early or mech.variant == "goa" else None),
        cross_bits=(_count_crossings(c.cross_bits, downward & _mask_if(active, k))
                    if mech.recross_falls else None),
        var=(_variant_update(params, action, c.var, active, n + 1, q_new, t_new, foot_y, cross_k,
                             c.vmax, write) if mech.variant != "table" else None),
    )


def swing_status(crossed, resolved, valid, x_event, work, below, lifted):
    """Status codes [K] from a finished swing's per-height records (see :mod:`status`).

    x_event [K, 4]: Poincaré state at each height's event sample; work [K]: hip work [J];
    below, lifted [K]: the foot-below-terrain and stance-liftoff records before the event.
    """
    finite = jnp.all(jnp.isfinite(x_event), axis=-1) & jnp.isfinite(work)
    fast = ~finite | jnp.any(~(jnp.abs(x_event[:, 2:]) <= MAX_JOINT_RATE_RADPS), axis=-1)
    s = jnp.full(crossed.shape, st.CROSSED, jnp.int32)
    s = jnp.where(crossed & ~(x_event[:, 1] > 0), st.NONPOSITIVE_STEP, s)
    s = jnp.where(crossed & fast, st.OVERSPEED, s)
    s = jnp.where(crossed & below, st.FOOT_BELOW_TERRAIN, s)
    s = jnp.where(crossed & lifted, st.STANCE_LIFTOFF, s)
    s = jnp.where(~crossed & resolved, st.HIP_DOWN, s)
    s = jnp.where(~resolved, st.TIMED_OUT, s)
    s = jnp.where(~crossed & fast, st.OVERSPEED, s)  # a "fall" that is a numerical blow-up
    return jnp.where(valid, s, st.NONPHYSICAL_INPUT)


def _finalize_appendix(params: ModelParams, c: SwingCarry, track_convergence: bool):
    """swing_finalize with the appendix's output switches (see compassgait.model.appendix)."""
    mech = params.mechanics
    dtype = c.q.dtype
    k = c.crossed.shape[0]
    slot = c.slot
    n_last = params.max_updates  # updates in the window; the appendix's num_max = n_last + 1
    crossed = c.crossed
    if mech.recross_falls:
        recrossed = crossed & (c.n_cross > 1)
        crossed = crossed & ~recrossed
    else:
        recrossed = jnp.zeros_like(crossed)
    timed_out = ~c.resolved
    ev_n = c.ev_n[slot]
    at_n = jnp.where(timed_out, c.n, ev_n)
    x_event = jax.vmap(lambda qq: section_state(params, qq))(c.ev_q[slot])
    duration = at_n.astype(dtype) * params.dt
    if mech.output_sample_early:
        # HitList = floor(linear_index / K): one sample early for every height but the last,
        # whose duration is one sample late (and which falls if that is past the window).
        last = jnp.arange(k) == k - 1
        x_early = jax.vmap(lambda qq: section_state(params, qq))(c.ev_q_prev[slot])
        # the appendix overwrites the rates of its second-to-last sample with the final ones
        x_early = jnp.where((ev_n == n_last)[:, None], x_early.at[:, 2].set(c.q[2]), x_early)
        x_event = jnp.where(last[:, None], x_event, x_early)
        duration = jnp.where(last, (at_n + 1).astype(dtype) * params.dt, duration)
        crossed = crossed & ~(last & (ev_n == n_last))
    work = jnp.where(timed_out, c.e_pos - c.e_neg, c.ev_work[slot])
    vback = jnp.where(timed_out, c.vmax, c.ev_vback[slot])
    if mech.outcome_checks_off:
        status = jnp.where(crossed, st.CROSSED,
                           jnp.where(recrossed, st.RECROSSED,
                                     jnp.where(c.resolved & ~c.crossed, st.HIP_DOWN,
                                               st.TIMED_OUT))).astype(jnp.int32)
        status = jnp.where(c.valid, status, st.NONPHYSICAL_INPUT)
    else:
        x_end = jnp.where(timed_out[:, None], section_state(params, c.q)[None, :], x_event)
        status = swing_status(crossed, c.resolved, c.valid, x_end, work, c.below,
                              c.lift_n < at_n)
        # a recrossed height reads as resolved-but-not-crossed (hip down) to swing_status
        status = jnp.where(recrossed & (status == st.HIP_DOWN), st.RECROSSED, status)
    ok = status == st.CROSSED
    any_ok = jnp.any(ok)
    if mech.fallen_states:
        # fallen heights: the window's last sample, whose stance rate the appendix leaves at 0
        x_fall = section_state(params, c.q).at[2].set(0.0)
        next_state = jnp.where(ok[:, None], x_event, x_fall[None, :])
        duration = jnp.where(ok, duration, 0.0)
    else:
        next_state = jnp.where(ok[:, None], x_event, 0.0)
    if mech.distance_row:
        distance = jnp.where(any_ok, jnp.broadcast_to(next_state[min(1, k - 1), 0], (k,)), 0.0)
    else:
        distance = jnp.where(ok, x_event[:, 1], 0.0)
    hip_work = jnp.where(st.is_nonphysical_outcome(status) | ~jnp.isfinite(work), 0.0, work)
    if mech.energy_window:
        hip_work = jnp.zeros_like(work)  # impulse work only (see step_energy)
    return SwingOutcome(
        next_state=next_state, fallen=~ok, distance=distance, duration=duration,
        hip_work=hip_work, crossing_updates=jnp.where(ok, ev_n, -1),
        max_backward_rate=jnp.where(jnp.isfinite(vback), vback, 0.0),
        convergence_height=c.h_c if track_convergence else None,
        updates=updates_needed(c, track_convergence), status=status,
    )


def step_energy(impulse_energy, hip_work, status, params: ModelParams | None = None):
    """Energy [K] of a step [J]: impulse_energy (scalar) + hip_work [K] (digest §2), and 0 where
    the status is non-physical (input or outcome, codes 3-7): such steps are not walking steps,
    and their raw energies can be absurd (1e36 J with leg masses of 1e-4 kg, issue 14)."""
    bad = (status == st.NONPHYSICAL_INPUT) | st.is_nonphysical_outcome(status)
    if params is not None and params.mechanics.variant != "table":
        # StepToStepGetEnergy / StepToStepGOA: every height's energy, fallen or not
        return jnp.where(status == st.NONPHYSICAL_INPUT, 0.0, impulse_energy + hip_work)
    if params is not None and params.mechanics.energy_window:
        # the appendix: the push-off's work for every height, 0 if every height fell
        # (status [..., K]: the heights are the last axis)
        bad = bad | ~jnp.any(status == st.CROSSED, axis=-1, keepdims=True)
    return jnp.where(bad, 0.0, impulse_energy + hip_work)


def swing_finalize(params: ModelParams, c: SwingCarry,
                   track_convergence: bool = True) -> SwingOutcome:
    """Per-height outcome from a finished swing carry."""
    m = params.mechanics
    if m.variant in GOA_VARIANTS:
        return _finalize_goa(params, c, track_convergence)
    if m.variant == "get_energy":
        out = (_finalize_appendix(params, c, track_convergence)
               if (m.recross_falls or m.output_sample_early or m.fallen_states or m.distance_row
                   or m.energy_window or m.outcome_checks_off)
               else _finalize_text(params, c, track_convergence))
        return eqx.tree_at(lambda o: o.hip_work, out, _get_energy_hip(params, c, out.hip_work))
    if (m.recross_falls or m.output_sample_early or m.fallen_states or m.distance_row
            or m.energy_window or m.outcome_checks_off):
        return _finalize_appendix(params, c, track_convergence)
    return _finalize_text(params, c, track_convergence)


def _get_energy_hip(params: ModelParams, c: SwingCarry, like):
    """``StepToStepGetEnergy``'s sum |dE| over samples 1..min(final_index(1), W), every height."""
    v = c.var
    w = energy_window_samples(params)
    a1, a2 = _variant_window_sums(params, v)
    s = jnp.where(v.e_lim <= w - 2, v.e_cum_lim, jnp.where(v.e_lim == w - 1, a1, a2))
    return jnp.broadcast_to(s, like.shape).astype(like.dtype)


def _finalize_goa(params: ModelParams, c: SwingCarry, track_convergence: bool):
    """Per-height outcome of ``StepToStepGOA.m``, each height alone: the walking copy
    (``"goa"``) or the GA section's (``"goa_ga"``, ``"goa_ga_parens"``)."""
    v = c.var
    w = energy_window_samples(params)  # = max_updates + 1: the whole window
    dtype = c.q.dtype
    crossed = c.crossed
    ev_n = c.ev_n[c.slot]
    q_end = c.q.at[2:].set(0.0)
    if params.mechanics.variant == "goa":
        cs = jnp.where(crossed, ev_n + 1, w + 1)  # sample of the first crossing (w + 1: none)
        # the state at sample c - 1: ev_q_prev, with the final rates at sample w - 1 and zero
        # rates at sample w (no crossing)
        q_prev = c.ev_q_prev[c.slot]
        q_prev = jnp.where((cs - 1 == w - 1)[:, None], q_prev.at[:, 2:].set(c.q[2:]), q_prev)
        q_out = jnp.where(crossed[:, None], q_prev, q_end[None, :])
        n_out = cs - 1  # final_index as pushed: the state's sample, the duration, the search
        timed_out = ~crossed
        y_min_c = v.ev_y_min[c.slot]  # lowest over samples 1..c-1
    else:
        # GA copy: no final_index - 1, and final_index = w (= length(HitCheck_raw) - 1) with no
        # crossing; the state at sample c itself, with the window's rate quirk (sample w - 1
        # has the final rates, sample w zero rates)
        cs = jnp.where(crossed, ev_n + 1, w)
        q_hit = c.ev_q[c.slot]
        q_hit = jnp.where((cs == w - 1)[:, None], q_hit.at[:, 2:].set(c.q[2:]), q_hit)
        q_hit = jnp.where((cs == w)[:, None], q_hit.at[:, 2:].set(0.0), q_hit)
        q_out = jnp.where(crossed[:, None], q_hit, q_end[None, :])
        n_out = cs
        timed_out = cs == w  # is_fallen = (final_index == length(HitCheck_raw) - 1)
        t_hit = jax.vmap(trig)(c.ev_q[c.slot])
        y_hit = params.leg_length * (t_hit.s1 + t_hit.s12)  # swing-foot height at sample c
        y_min_c = jnp.minimum(v.ev_y_min[c.slot], y_hit)  # lowest over samples 1..c
    x = jax.vmap(lambda qq: section_state(params, qq))(q_out)
    converged = v.conv_j <= n_out
    y_conv = jnp.where(converged, v.y_conv, jnp.where(crossed, y_min_c, v.y_min))
    a1, a2 = _variant_window_sums(params, v)
    e = jnp.where(cs <= w - 2, v.ev_e_cum[c.slot], jnp.where(cs == w - 1, a1, a2))
    status = jnp.where(timed_out, st.TIMED_OUT,
                       jnp.where(converged, st.CROSSED, st.NOT_CONVERGED)).astype(jnp.int32)
    status = jnp.where(c.valid, status, st.NONPHYSICAL_INPUT)
    ok = status == st.CROSSED
    k = crossed.shape[0]
    vback = jnp.maximum(v.snap_vmax, c.q[2])
    return SwingOutcome(
        next_state=x, fallen=~ok, distance=x[:, 1], duration=n_out.astype(dtype) * params.dt,
        hip_work=e, crossing_updates=jnp.where(crossed, ev_n, -1),
        max_backward_rate=jnp.broadcast_to(jnp.where(jnp.isfinite(vback), vback, 0.0), (k,)),
        convergence_height=y_conv if track_convergence else None,
        updates=c.n, status=status,
    )


def _finalize_text(params: ModelParams, c: SwingCarry, track_convergence: bool) -> SwingOutcome:
    """swing_finalize of the text mechanics (and of switches that do not touch the outputs)."""
    dtype = c.q.dtype
    crossed = c.crossed
    timed_out = ~c.resolved
    slot = c.slot
    x_event = jax.vmap(lambda qq: section_state(params, qq))(c.ev_q[slot])
    at_n = jnp.where(timed_out, c.n, c.ev_n[slot])
    work = jnp.where(timed_out, c.e_pos - c.e_neg, c.ev_work[slot])
    vback = jnp.where(timed_out, c.vmax, c.ev_vback[slot])
    x_end = jnp.where(timed_out[:, None], section_state(params, c.q)[None, :], x_event)
    status = swing_status(crossed, c.resolved, c.valid, x_end, work, c.below, c.lift_n < at_n)
    ok = status == st.CROSSED
    bad_outcome = st.is_nonphysical_outcome(status) | ~jnp.isfinite(work)
    return SwingOutcome(
        next_state=jnp.where(ok[:, None], x_event, 0.0), fallen=~ok,
        distance=jnp.where(ok, x_event[:, 1], 0.0),
        duration=at_n.astype(dtype) * params.dt, hip_work=jnp.where(bad_outcome, 0.0, work),
        crossing_updates=jnp.where(ok, at_n, -1),
        max_backward_rate=jnp.where(jnp.isfinite(vback), vback, 0.0),
        convergence_height=c.h_c if track_convergence else None,
        updates=updates_needed(c, track_convergence), status=status,
    )


def params_recross(c: SwingCarry) -> bool:
    """Whether the carry counts every crossing (the appendix's ``recross_falls``; static)."""
    return c.cross_bits is not None


def updates_needed(c: SwingCarry, track_convergence: bool = True):
    """Integration updates the example needed: the last event (or the limit, if some height
    timed out), and the end of the convergence search when tracked. Equals the update count
    of an early-stopped loop, and stays exact when a lane idles past its finish."""
    if params_recross(c) or c.var is not None:
        return c.n  # the appendix's recross_falls / variants integrate the whole window
    resolved_n = jnp.max(jnp.where(c.resolved, c.ev_n[c.slot], 0))
    needed = jnp.where(jnp.all(c.resolved), resolved_n, c.n)
    if track_convergence:
        needed = jnp.maximum(needed, jnp.where(c.conv_over, c.conv_n, c.n))
    return needed


def swing_unchecked(params: ModelParams, q_post, action: Controller, heights, *,
                    valid=True, track_convergence: bool = True,
                    early_stop: bool = True) -> SwingOutcome:
    """Traced core of :func:`swing` (no input checks). ``valid=False`` marks all fallen."""
    heights = jnp.asarray(heights)
    init = swing_init(params, q_post, action, heights, valid)
    if early_stop:
        def cond(c):
            return swing_pending(params, c, track_convergence)
    else:
        def cond(c):
            return c.n < params.max_updates
    c = jax.lax.while_loop(cond, lambda c: swing_update(params, action, heights, c), init)
    return swing_finalize(params, c, track_convergence)


def step_unchecked(params: ModelParams, x, action: Controller, heights, *,
                   track_convergence: bool = True, early_stop: bool = True) -> StepOutcome:
    """Traced core of :func:`step`: joint_state -> impact -> swing, no Python-level checks.

    Non-physical states give ``physical=False`` and every height NONPHYSICAL_INPUT (never NaN).
    """
    x = jnp.asarray(x)
    q_pre, physical = joint_state_unchecked(params, x)
    imp = impact(params, q_pre, action.impulse)
    sw = swing_unchecked(params, imp.q_post, action, heights, valid=physical,
                         track_convergence=track_convergence, early_stop=early_stop)
    return StepOutcome(
        next_state=sw.next_state, fallen=sw.fallen, distance=sw.distance,
        duration=sw.duration,
        energy=step_energy(imp.impulse_energy, sw.hip_work, sw.status, params),
        crossing_updates=sw.crossing_updates, max_backward_rate=sw.max_backward_rate,
        convergence_height=sw.convergence_height, impulse_energy=imp.impulse_energy,
        collision_loss=imp.collision_loss, physical=physical, updates=sw.updates,
        status=sw.status,
    )


@functools.partial(jax.jit, static_argnames=("track_convergence", "early_stop"))
def _step_jit(params, x, action, heights, track_convergence=True, early_stop=True):
    return step_unchecked(params, x, action, heights, track_convergence=track_convergence,
                          early_stop=early_stop)


@functools.partial(jax.jit, static_argnames=("track_convergence", "early_stop"))
def _swing_jit(params, q_post, action, heights, track_convergence=True, early_stop=True):
    return swing_unchecked(params, q_post, action, heights,
                           track_convergence=track_convergence, early_stop=early_stop)


def step(params: ModelParams, x, action: Controller, heights, *, track_convergence: bool = True,
         early_stop: bool = True) -> StepOutcome:
    """One step from Poincaré state ``x`` [4] (SI) with ``action`` for each of ``heights`` [K].

    Push-off along the trailing leg, plastic heel strike, leg swap, then the swing with the
    controller's torque (``action.torque``; the thesis's gain-scheduled PD for an
    :class:`~compassgait.control.action.Action`, or any
    :class:`~compassgait.control.base.Controller`) until each height's crossing. Pure and
    jitted; ``jax.vmap`` it over states, stacked actions or stacked params. Concrete inputs
    are validated (a non-physical state, empty heights, a mismatched shape, a controller that
    is not one raise ``ValueError``); traced inputs are not, and non-physical traced states
    come back fallen with ``physical=False``.

    ``track_convergence=False`` skips the convergence-height search (faster; the field is
    ``None``). ``early_stop=False`` integrates every swing to ``max_step_time`` (same results).
    """
    if concrete(x) is not None:
        xa = np.asarray(x)
        if xa.shape != (4,):
            raise ValueError(f"x: expected one Poincaré state of shape [4], got {xa.shape}; "
                             "use jax.vmap over step for batches")
        check_states(params, xa)
    check_controller(action, "action", stacked=False)
    check_heights(heights)
    return _step_jit(params, x, action, heights, track_convergence=track_convergence,
                     early_stop=early_stop)


def swing(params: ModelParams, q_post, action: Controller, heights, *,
          track_convergence: bool = True, early_stop: bool = True) -> SwingOutcome:
    """The continuous phase from post-impact joint state ``q_post`` [4] for ``heights`` [K].

    Returns a :class:`SwingOutcome` (hip work in place of total energy).
    """
    qa = concrete(q_post)
    if qa is not None:
        if qa.shape != (4,):
            raise ValueError(f"q_post: expected shape [4], got {qa.shape}")
        require_finite("q_post", qa)
    check_controller(action, "action", stacked=False)
    check_heights(heights)
    return _swing_jit(params, jnp.asarray(q_post), action, heights,
                      track_convergence=track_convergence, early_stop=early_stop)


__all__ = [
    "CONVERGENCE_ANGLE_TOL_RAD", "CONVERGENCE_RATE_TOL_RADPS", "FOOT_PENETRATION_TOL_M",
    "MAX_JOINT_RATE_RADPS", "StepOutcome", "SwingCarry", "SwingOutcome", "VariantCarry",
    "WORD_BITS", "all_bits", "n_words", "pack_tests", "params_recross", "stance_normal_force",
    "step", "step_energy", "step_unchecked", "swing", "swing_finalize", "swing_init",
    "swing_pending", "swing_status", "swing_unchecked", "swing_update", "unpack_bits",
    "updates_needed",
]
