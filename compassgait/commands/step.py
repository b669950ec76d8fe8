"""``compassgait step``: one thesis step for all 17 terrain heights, printed as a table."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("step", help="simulate one step for every terrain height and print a table",
                       description="Simulate one step of the compass-gait walker from a Poincaré "
                                   "state (thesis units: m, m, deg/s, deg/s) with the Table 6.2 "
                                   "heuristic action at weight w, for each of the 17 thesis "
                                   "terrain heights, and print the outcome table.")
    p.add_argument("--state", type=float, nargs=4, metavar=("X1_M", "X2_M", "X3_DEGPS", "X4_DEGPS"),
                   default=(0.0, 0.46, -70.0, 0.0),
                   help="Poincaré state X1 [m], X2 [m] (> 0), X3, X4 [deg/s] (default: Table "
                        "6.1's %(default)s)")
    p.add_argument("--alpha-des-deg", type=float, default=27.5,
                   help="step size alpha_des in (0, 180) [deg] (default %(default)s)")
    p.add_argument("--w", type=float, default=0.4,
                   help="heuristic energy-speed weight in [0, 1] (Table 6.2; default %(default)s)")
    p.add_argument("--impulse", type=float, default=None,
                   help="override the push-off impulse, finite and >= 0 [N·s] (default: the "
                        "heuristic's impulse at --w)")
    p.add_argument("--integrator", choices=("semi_implicit_euler", "rk4"),
                   default="semi_implicit_euler", help="swing integrator (default %(default)s)")
    p.add_argument("--json", default=None,
                   help="also write the outcome as JSON to this file (default: none)")
    p.set_defaults(func=run, check=check)


def check(args) -> None:
    """Every option and the output path, before JAX is imported."""
    from compassgait._validate import require_number
    from compassgait.io import check_output_path

    require_number("--w", args.w, lo=0.0, hi=1.0)
    require_number("--alpha-des-deg", args.alpha_des_deg, lo=0.0, hi=180.0, lo_open=True,
                   hi_open=True, unit="deg")
    if args.impulse is not None:
        require_number("--impulse", args.impulse, lo=0.0, unit="N·s")
    for name, v in zip(("X1", "X2", "X3", "X4"), args.state, strict=True):
        require_number(f"--state {name}", v)
    if args.json:
        check_output_path(args.json, "--json")


def run(args) -> int:
    import jax.numpy as jnp
    import numpy as np

    from compassgait import thesis
    from compassgait.control.action import Action
    from compassgait.control.heuristic import heuristic_action
    from compassgait.io import write_json
    from compassgait.model.params import ModelParams
    from compassgait.step import step

    action = heuristic_action(thesis.TABLE_6_2_BOUNDS, args.w, args.alpha_des_deg * thesis.DEG)
    if args.impulse is not None:  # through Action's constructor, so its checks apply
        action = Action(alpha_des=action.alpha_des, impulse=jnp.asarray(args.impulse),
                        kp=action.kp, kd=action.kd, sector_bounds=action.sector_bounds)
    impulse = float(action.impulse)
    params = ModelParams(integrator=args.integrator)
    x = thesis.state_si(args.state)
    heights = np.array(thesis.TERRAIN_HEIGHTS_M)
    out = step(params, x, action, heights)
    mass_g = float(params.total_mass) * float(params.gravity)
    print(f"state X = {tuple(args.state)} (m, m, deg/s, deg/s), alpha_des = "
          f"{args.alpha_des_deg} deg, impulse = {impulse:.4f} N·s, w = {args.w}")
    print(f"push-off energy {float(out.impulse_energy):.4f} J, heel-strike loss "
          f"{float(out.collision_loss):.4f} J")
    hdr = (f"{'height_m':>9} {'fallen':>6} {'updates':>7} {'X1_m':>8} {'X2_m':>7} "
           f"{'X3_deg/s':>9} {'X4_deg/s':>9} {'time_s':>7} {'energy_J':>9} {'speed_m/s':>9} "
           f"{'SCT':>7}")
    print(hdr)
    rows = []
    for i, h in enumerate(heights):
        fallen = bool(out.fallen[i])
        xs = thesis.state_thesis_units(np.asarray(out.next_state[i]))
        t = float(out.duration[i])
        e = float(out.energy[i])
        d = float(out.distance[i])
        speed = d / t if not fallen and t > 0 else float("nan")
        sct = e / (mass_g * d) if not fallen and d > 0 else float("nan")
        rows.append(dict(height_m=float(h), fallen=fallen,
                         crossing_updates=int(out.crossing_updates[i]),
                         next_state_thesis_units=xs.tolist(), duration_s=t, energy_j=e,
                         distance_m=d, speed_mps=None if fallen else speed,
                         sct=None if fallen else sct))
        if fallen:
            print(f"{h:>9.3f} {'yes':>6} {'-':>7} {'-':>8} {'-':>7} {'-':>9} {'-':>9} "
                  f"{'-':>7} {'-':>9} {'-':>9} {'-':>7}")
        else:
            print(f"{h:>9.3f} {'no':>6} {int(out.crossing_updates[i]):>7d} {xs[0]:>8.4f} "
                  f"{xs[1]:>7.4f} {xs[2]:>9.2f} {xs[3]:>9.2f} {t:>7.3f} {e:>9.4f} "
                  f"{speed:>9.4f} {sct:>7.4f}")
    print("SCT = energy / (M g distance), M = total mass "
          f"{float(params.total_mass):g} kg (the thesis's appendix divides by 3 g instead)")
    if args.json:
        write_json(args.json, dict(state_thesis_units=list(args.state),
                                   alpha_des_deg=args.alpha_des_deg, impulse=impulse, w=args.w,
                                   rows=rows))
        print(f"wrote {args.json}")
    return 0


__all__ = ["check", "register", "run"]
