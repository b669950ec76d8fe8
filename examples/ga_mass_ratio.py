"""The chapter-3 genetic algorithm on a walker with another leg-to-hip mass ratio.

What it shows: the thesis's GA (Eq. 3.3-3.11, Table 3.1 bounds, Table 3.2 state box) on a
model of your own, here legs of 1 kg and a 4 kg hip (r = m / m_h = 0.25; the thesis's is
1.0), swept over energy:speed weight ratios from 10:1 to 1:43 in one call. Each winner is
validated on fresh states from the box; the validated winners trace the model's energy-speed
frontier (compare Fig. 3.3 and docs/results.md, "Leg-to-hip mass ratio").

How long: ``--tiny`` took 19 s of CPU time on a 2-core machine, mostly JAX compilation
(1-3 min of wall time on a shared machine). The default settings
(5 weight ratios x 2 seeds x 60 generations) run longer and are not timed.

    python examples/ga_mass_ratio.py --tiny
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
    import numpy as np

    import compassgait as cg

    params = cg.ModelParams(leg_mass=1.0, hip_mass=4.0, max_step_time=2.0 if args.tiny else 5.0)
    if args.tiny:
        static = {"n_offspring": 4, "n_test_states": 1, "max_generations": 2, "n_validation": 4}
        n_ratios, n_seeds = 2, 1
    else:
        static = {"n_offspring": 50, "n_test_states": 3, "max_generations": 60,
                  "n_validation": 200}
        n_ratios, n_seeds = 5, 2
    config = cg.GAConfig.thesis(**static)

    # energy:speed weight ratios 10:1 .. 1:43 with w_E + w_S fixed (Eq. 3.11)
    r = np.geomspace(10.0, 1.0 / 43.0, n_ratios)
    w_sum = float(config.w_energy + config.w_speed)
    w_energy, w_speed = w_sum * r / (1 + r), w_sum / (1 + r)
    res, we, ws = cg.sweep(jax.random.PRNGKey(0), params, config, w_energy, w_speed, n_seeds)

    v = res.validation
    rows = []
    for i in range(we.shape[0]):
        rows.append({"w_energy": float(we[i]), "w_speed": float(ws[i]),
                     "generations": int(res.n_generations[i]),
                     "validated": bool(v.validated[i]), "speed_mps": float(v.speed_mean[i]),
                     "sct": float(v.sct_mean[i])})
        print(f"w_E:w_S = {we[i]:5.2f}:{ws[i]:5.2f}  generations {rows[-1]['generations']:3d}  "
              f"validated {rows[-1]['validated']!s:5}  speed {rows[-1]['speed_mps']:.3f} m/s  "
              f"SCT {rows[-1]['sct']:.3f}")
    return {"runs": rows}


if __name__ == "__main__":
    main()
