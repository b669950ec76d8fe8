"""The step's data: its outcomes (:class:`SwingOutcome`, :class:`StepOutcome`), the swing's loop
carry (:class:`SwingCarry`, with the appendix variants' :class:`VariantCarry`), and what is read
off a finished carry (status codes, energy, updates needed)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from compassgait import status as st
from compassgait.model.dynamics import Trig
from compassgait.model.params import ModelParams
from compassgait.step.bits import unpack_bits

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


def step_energy(impulse_energy, hip_work, status, params: ModelParams | None = None):
    """Energy [K] of a step [J]: impulse_energy (scalar) + hip_work [K] (digest §2), and 0 where
    the status is non-physical (input or outcome, codes 3-7): such steps are not walking steps,
    and their raw energies can be absurd (1e36 J with leg masses of 1e-4 kg)."""
    bad = (status == st.NONPHYSICAL_INPUT) | st.is_nonphysical_outcome(status)
    if params is not None and params.mechanics.variant != "table":
        # StepToStepGetEnergy / StepToStepGOA: every height's energy, fallen or not
        return jnp.where(status == st.NONPHYSICAL_INPUT, 0.0, impulse_energy + hip_work)
    if params is not None and params.mechanics.energy_window:
        # the appendix: the push-off's work for every height, 0 if every height fell
        # (status [..., K]: the heights are the last axis)
        bad = bad | ~jnp.any(status == st.CROSSED, axis=-1, keepdims=True)
    return jnp.where(bad, 0.0, impulse_energy + hip_work)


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


__all__ = [
    "CONVERGENCE_ANGLE_TOL_RAD", "CONVERGENCE_RATE_TOL_RADPS", "FOOT_PENETRATION_TOL_M",
    "MAX_JOINT_RATE_RADPS", "StepOutcome", "SwingCarry", "SwingOutcome", "VariantCarry",
    "params_recross", "step_energy", "swing_status", "updates_needed",
]
