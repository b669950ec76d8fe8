"""Effect of each appendix-code defect (digest §6) on one walking step.

The step: X = (0, 0.46 m, -70 deg/s, 0), alpha_des = 27.5 deg, the Table 6.2 heuristic at
w = 0.4 (P = 3.558 N·s), the 17 thesis heights. For each defect we rebuild that one piece the
appendix's way on top of the project's (correct) model and report what changes; the numbers
go to ``docs/fidelity.md``.

    python experiments/fidelity_step.py [--out DIR] [--set w=0.0]
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from compassgait import thesis
from compassgait.control.action import Action
from compassgait.experiment import parse_config
from compassgait.io import write_json
from compassgait.model.dynamics import mechanical_energy, trig
from compassgait.model.impact import floating_mass_matrix, impact, solve_spd
from compassgait.model.kinematics import TWO_PI, joint_state_unchecked, unit
from compassgait.model.params import ModelParams
from compassgait.step import swing_finalize, swing_init, swing_update

CONFIG = {
    "state_thesis_units": list(thesis.TABLE_6_1["state"]),
    "alpha_des_deg": thesis.TABLE_6_1["alpha_des_deg"],
    "w": 0.4,
    "appendix_pushoff_angle_deg": 54.7,
    "appendix_window_s": 1.5,
}
QUICK: dict = {}
TINY: dict = {}
"""(One step per case: quick and tiny are the full settings.)"""


def heuristic(cfg) -> Action:
    b, w = thesis.TABLE_6_2_BOUNDS, cfg["w"]
    return Action.ramped(cfg["alpha_des_deg"] * thesis.DEG, b[0] + w * (b[1] - b[0]),
                         b[2] + w * (b[3] - b[2]), b[4] + w * (b[5] - b[4]))


def impact_variant(params, q, impulse, push_angle=None, absolute_swap_rate=False):
    """The project's impact with one appendix defect switched on."""
    mass_matrix, j_lead = floating_mass_matrix(params, q)
    v0 = jnp.stack([0.0, 0.0, q[2], q[3]])
    direction = unit(q[0]) if push_angle is None else unit(jnp.asarray(push_angle))
    v1 = v0 + solve_spd(mass_matrix, jnp.concatenate([impulse * direction, jnp.zeros(2)]))
    minv_jt = solve_spd(mass_matrix, j_lead.T)
    v2 = v1 - minv_jt @ solve_spd(j_lead @ minv_jt, j_lead @ v1)
    rate2 = v2[2] if absolute_swap_rate else -v2[3]
    q_post = jnp.stack([jnp.mod(q[0] + q[1] + jnp.pi, TWO_PI), jnp.mod(-q[1], TWO_PI),
                        v2[2] + v2[3], rate2])
    e_imp = 0.5 * v1 @ mass_matrix @ v1 - 0.5 * v0 @ mass_matrix @ v0
    return q_post, e_imp


def swing_with_trajectory(params, q_post, action, heights):
    """Swing outcome plus the joint-state trajectory over the whole window [n_max + 1, 4]."""
    n = params.max_updates

    def body(c, _):
        c = swing_update(params, action, heights, c)
        return c, c.q

    c0 = swing_init(params, q_post, action, heights)
    c, traj = jax.lax.scan(body, c0, None, length=n)
    return swing_finalize(params, c), jnp.concatenate([q_post[None], traj])


def summarize(params, x_out, fallen, energy, duration):
    ok = ~np.asarray(fallen)
    sct = np.where(ok, np.asarray(energy) / (float(params.total_mass) * 9.81 *
                                             np.maximum(np.asarray(x_out)[:, 1], 1e-12)), np.nan)
    return {"fallen_rows": int((~ok).sum()),
            "distance_m": np.asarray(x_out)[:, 1].round(5).tolist(),
            "energy_j": np.asarray(energy).round(4).tolist(),
            "duration_s": np.asarray(duration).round(4).tolist(),
            "sct_total_mass": np.round(sct, 4).tolist()}


class _Reference(NamedTuple):
    """The project's step from the walking state, that every defect is measured against."""

    params: ModelParams
    action: Action
    heights: jax.Array
    q_pre: jax.Array
    ref_imp: object  # the impact's result
    ref: object  # the swing's result [17 heights]
    traj: jax.Array  # the swing's trajectory
    e_imp: float  # the impulse's energy [J]
    run: object  # (q_post, impulse energy) -> (swing, trajectory, energy)


def _impact_defects(cfg, r: _Reference, results: dict, rows: list) -> None:
    """Defects 1-2: the push-off direction and the interleg rate after the swap."""
    params, action, heights, q_pre, ref_imp, ref, traj, e_imp, run = r
    # 1. push-off direction from another frame
    q1, e1 = impact_variant(params, q_pre, action.impulse,
                            push_angle=np.deg2rad(cfg["appendix_pushoff_angle_deg"]))
    v1, _, e1 = run(q1, e1)
    results["pushoff_direction"] = summarize(params, v1.next_state, v1.fallen,
                                             e1 + np.asarray(v1.hip_work), v1.duration)
    results["pushoff_direction"]["impulse_energy_j"] = e1
    rows.append(("push-off along 54.7 deg instead of the trailing leg",
                 f"impulse KE {e_imp:.3f} -> {e1:.3f} J; step time (delta=0) "
                 f"{float(ref.duration[8]):.3f} -> {float(v1.duration[8]):.3f} s; falls "
                 f"{results['project']['fallen_rows']} -> {int(np.sum(v1.fallen))} of 17"))

    # 2. new interleg rate = old stance leg's absolute rate
    q2, e2 = impact_variant(params, q_pre, action.impulse, absolute_swap_rate=True)
    v2, _, _ = run(q2, e2)
    results["swap_rate"] = summarize(params, v2.next_state, v2.fallen,
                                     float(e2) + np.asarray(v2.hip_work), v2.duration)
    results["swap_rate"]["post_impact_rate2_radps"] = {"project": float(ref_imp.q_post[3]),
                                                       "appendix": float(q2[3])}
    rows.append(("interleg rate after swap = old stance absolute rate",
                 f"theta2_dot+ {float(ref_imp.q_post[3]):.3f} -> {float(q2[3]):.3f} rad/s; step "
                 f"time (delta=0) {float(ref.duration[8]):.3f} -> {float(v2.duration[8]):.3f} s; "
                 f"falls {int(np.sum(v2.fallen))} of 17"))


def _reporting_defects(cfg, r: _Reference, results: dict, rows: list) -> None:
    """Defects 3-5: the reported state, the distance and the energy."""
    params, action, heights, q_pre, ref_imp, ref, traj, e_imp, run = r
    ref_energy = np.asarray(e_imp + np.asarray(ref.hip_work))
    # 3. states one sample before the crossing
    n = np.asarray(ref.crossing_updates)
    ok = n > 0
    early = np.zeros((17, 4))
    for k in np.nonzero(ok)[0]:
        qk = traj[n[k] - 1]
        t = trig(qk)
        early[k] = [-(t.s1 + t.s12), t.c1 + t.c12, qk[2], qk[3]]
    diff = np.abs(early - np.asarray(ref.next_state))[ok]
    results["one_sample_early"] = {"max_abs_diff_X": diff.max(0).tolist()}
    dmax = diff.max(0)
    rows.append(("reported state one sample before the crossing",
                 f"max |dX| = ({dmax[0]:.2e} m, {dmax[1]:.2e} m, "
                 f"{np.rad2deg(dmax[2]):.2f} deg/s, {np.rad2deg(dmax[3]):.2f} deg/s)"))

    # 4. distance read from X1 of the second terrain row
    d_app = float(ref.next_state[1, 0])
    results["distance_from_x1"] = {"project_distance_m": float(ref.distance[1]),
                                   "appendix_distance_m": d_app}
    rows.append(("distance = X1 of the second terrain row",
                 f"{float(ref.distance[1]):.4f} m -> {d_app:.4f} m (sign and size wrong)"))

    # 5. energy from total-energy differences over a fixed window, shared by all rows
    first = int(n[ok][0]) if ok.any() else params.max_updates
    ke, pe = jax.vmap(lambda q: mechanical_energy(params, q))(traj[: first + 1])
    total = np.asarray(ke + pe)
    delta = np.diff(total)
    window_energy = e_imp + delta[delta > 0].sum() + np.abs(delta[delta < 0]).sum()
    results["fixed_window_energy"] = {"appendix_style_j": float(window_energy),
                                      "project_per_row_j": ref_energy.round(4).tolist(),
                                      "window_updates": first}
    rows.append(("energy = total-energy increments over a fixed window",
                 f"{window_energy:.3f} J for every row vs {ref_energy.min():.3f}-"
                 f"{ref_energy.max():.3f} J (impulse + |hip work| to each crossing)"))


def _time_limit(cfg, r: _Reference, results: dict, rows: list) -> None:
    """Defect 6: the appendix's 1.5 s step window against the text's 5 s."""
    params, action, heights, q_pre, ref_imp, ref, traj, e_imp, run = r
    # 6. the appendix's shorter window (1.5 s) vs the text's 5 s
    long = ModelParams()
    sw5 = jax.jit(lambda q: swing_finalize(long, jax.lax.while_loop(
        lambda c: c.n < long.max_updates,
        lambda c: swing_update(long, action, heights, c),
        swing_init(long, q, action, heights))))(ref_imp.q_post)
    results["time_limit"] = {"falls_1p5s": int(np.sum(ref.fallen)),
                             "falls_5s": int(np.sum(sw5.fallen))}
    rows.append(("max step time 1.5 s (appendix) vs 5 s (text)",
                 f"falls {int(np.sum(ref.fallen))} vs {int(np.sum(sw5.fallen))} of 17"))


def main(argv=None) -> dict:
    cfg, out_dir = parse_config("fidelity_step", __doc__.splitlines()[0], CONFIG, QUICK, argv,
                                tiny=TINY)
    params = ModelParams(max_step_time=cfg["appendix_window_s"] - 1e-3)  # 1499 updates
    heights = jnp.asarray(thesis.TERRAIN_HEIGHTS_M)
    action = heuristic(cfg)
    x = jnp.asarray(thesis.state_si(cfg["state_thesis_units"]))
    q_pre, _ = joint_state_unchecked(params, x)
    leg_angle_deg = float(np.rad2deg(q_pre[0]))

    def run(q_post, e_imp):
        sw, traj = jax.jit(swing_with_trajectory)(params, q_post, action, heights)
        return sw, traj, float(e_imp)

    ref_imp = impact(params, q_pre, action.impulse)
    ref, traj, e_imp = run(ref_imp.q_post, ref_imp.impulse_energy)
    sw_energy = e_imp + np.asarray(ref.hip_work)
    results = {"step": {"state_thesis_units": cfg["state_thesis_units"],
                        "alpha_des_deg": cfg["alpha_des_deg"], "w": cfg["w"],
                        "impulse_Ns": float(action.impulse),
                        "trailing_leg_angle_deg": leg_angle_deg},
               "project": summarize(params, ref.next_state, ref.fallen, sw_energy,
                                    ref.duration)}
    r = _Reference(params, action, heights, q_pre, ref_imp, ref, traj, e_imp, run)
    rows = []
    for defects in (_impact_defects, _reporting_defects, _time_limit):
        defects(cfg, r, results, rows)
    results["table"] = [{"defect": a, "effect": b} for a, b in rows]
    write_json(out_dir / "summary.json", results)
    print(f"walking step X = {cfg['state_thesis_units']} (thesis units), alpha_des = "
          f"{cfg['alpha_des_deg']} deg, P = {float(action.impulse):.3f} N·s, trailing leg at "
          f"{leg_angle_deg:.1f} deg")
    for a, b in rows:
        print(f"- {a}: {b}")
    print(f"wrote {out_dir / 'summary.json'}")
    return results


__all__ = [
    "CONFIG", "QUICK", "TINY", "heuristic", "impact_variant", "main", "summarize",
    "swing_with_trajectory",
]


if __name__ == "__main__":
    main()
