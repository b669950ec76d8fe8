"""Bring your own controller: a user-written hip controller through table, policy and walks.

What it shows: a controller is a small ``equinox.Module`` subclass of
``compassgait.control.Controller`` (fields ``alpha_des`` [rad] and ``impulse`` [N·s], a method
``torque(alpha, alpha_dot, t)`` [N·m]); no library edit is needed. The example writes a PD law
with a constant feed-forward bias, checks that with zero bias it steps exactly as the thesis's
PD (``Action.robustness_pd``), stacks a few of them into an action set, builds the transition
table, solves the robustness value iteration (Eq. 5.3) and walks the policy in the closed loop
on the continuous model.

How long: ``--tiny`` (a 144-state grid, 4 controllers, 3 heights) took 104 s of wall time
(43 s of CPU, mostly JAX compilation) on the shared 2-core machine at load ~16. The default
settings (the 2,000-state stride-2 grid, 8 controllers, 17 heights) run longer and are not
timed.

    python examples/byo_controller.py --tiny
"""

from __future__ import annotations

import argparse


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tiny", action="store_true", help="seconds-long settings (for tests)")
    args = p.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)  # float64 at the entry point
    from compassgait.compile_cache import enable_compile_cache

    enable_compile_cache()  # compiled programs kept between runs (docs/performance.md)
    import jax.numpy as jnp
    import numpy as np

    import compassgait as cg
    from compassgait.control import Controller, stack_controllers

    class BiasedPD(Controller):
        """tau = bias + kp (alpha_des - alpha) - kd alpha_dot (SI gains)."""

        alpha_des: jnp.ndarray
        impulse: jnp.ndarray
        kp: jnp.ndarray
        kd: jnp.ndarray
        bias: jnp.ndarray

        def torque(self, alpha, alpha_dot, t):
            return self.bias + self.kp * (self.alpha_des - alpha) - self.kd * alpha_dot

    kp, kd, impulse = 10.0 / cg.thesis.DEG, 1.0 / cg.thesis.DEG, 2.0   # chapter 5's PD
    f = lambda v: jnp.asarray(v, jnp.float64)
    params = cg.ModelParams(max_step_time=1.5 if args.tiny else 5.0)
    x0 = cg.thesis.state_si(cg.thesis.WALK_START_STATE)

    # 1. with zero bias it is the thesis's PD: the same step outcome
    mine = BiasedPD(f(np.deg2rad(27.5)), f(impulse), f(kp), f(kd), f(0.0))
    heights17 = np.asarray(cg.thesis.TERRAIN_HEIGHTS_M)
    a = cg.step(params, x0, mine, heights17)
    b = cg.step(params, x0, cg.Action.robustness_pd(np.deg2rad(27.5)), heights17)
    gap = float(jnp.max(jnp.abs(a.next_state - b.next_state)))
    print(f"BiasedPD(bias=0) vs Action.robustness_pd: max |next state difference| {gap:.2e}")

    # 2. an action set of user controllers -> table -> value iteration -> closed loop
    if args.tiny:
        grid = cg.Grid([-0.03, 0.0, 0.03], [0.34, 0.46, 0.58, 0.7],
                       np.deg2rad([-140.0, -100.0, -60.0, -20.0]),
                       np.deg2rad([-20.0, 0.0, 20.0]))
        heights, alphas, biases = np.array([0.01, 0.0, -0.01]), [25.0, 30.0], [0.0, 2.0]
    else:
        grid, heights = cg.Grid.strided(2), heights17
        alphas, biases = [20.0, 25.0, 30.0, 35.0], [0.0, 2.0]
    actions = stack_controllers([BiasedPD(f(np.deg2rad(al)), f(impulse), f(kp), f(kd), f(bi))
                                 for al in alphas for bi in biases])
    table = cg.build_table(params, grid, actions, heights, progress=False)
    probs = cg.terrain.gaussian(0.005, heights)
    vi = cg.value_iteration(table, probs, cg.robustness_cost(table))
    st = cg.closed_loop_walks(jax.random.PRNGKey(0), params, grid, actions, vi.policy, x0,
                              probs, 8, heights=heights, max_steps=10 if args.tiny else 200,
                              off_grid="nearest")
    used = np.bincount(np.asarray(vi.policy)[1:], minlength=len(alphas) * len(biases))
    print(f"table {tuple(table.next_index.shape)}; policy uses each controller "
          f"{used.tolist()} times")
    print(f"closed loop: {int(np.sum(st.steps))} steps by 8 walkers, "
          f"{int(np.sum(st.fell))} falls, {float(np.sum(st.distance)):.2f} m")
    return {"step_gap": gap, "steps": int(np.sum(st.steps))}


if __name__ == "__main__":
    main()
