"""Robustness against terrain roughness: MFPT vs sigma (the thesis's Fig. 5.6), your grid.

What it shows: one transition table serves every terrain distribution. The robustness policy
(Eq. 5.3 cost, the 9 PD actions of chapter 5) is solved for several Gaussian roughness values
in ONE batched value-iteration call (probabilities [B, K]), and each policy's mean
first-passage time (MFPT, expected steps to a fall) comes from the quasi-stationary
distribution of its chain. A Monte Carlo walk on the chain checks the roughest value.
MFPT = inf means the chain has a class of states that never falls (a property of nearest-bin
chains, see docs/findings.md).

How long: ``--tiny`` took 35 s of CPU time on a 2-core machine, mostly JAX compilation
(1-3 min of wall time on a shared machine). The default settings
(2,001-state grid, 6 roughness values) run longer and are not timed.

    python examples/roughness_sweep.py --tiny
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

    params = cg.ModelParams(max_step_time=2.0 if args.tiny else 5.0)
    actions = cg.robustness_actions()               # chapter 5: one PD controller, 9 step sizes
    grid = cg.Grid.strided((6, 4, 6, 4) if args.tiny else 2)
    table = cg.build_table(params, grid, actions, progress=False)

    sigmas = np.linspace(0.006, 0.0125, 3 if args.tiny else 6)   # roughness [m]
    probs = cg.terrain.gaussian(sigmas, table.heights)            # [B, K]
    vi = cg.value_iteration(table, probs, cg.robustness_cost(table))  # one batched call
    rows = []
    for b, s in enumerate(sigmas):
        m = cg.mfpt(table, probs[b], vi.policy[b])
        rows.append((float(s), float(m.mfpt)))
        print(f"sigma {s * 100:.2f} cm: MFPT {float(m.mfpt):.4g} steps "
              f"({int(vi.iterations[b])} VI sweeps)")

    # Monte Carlo check at the roughest value: walkers on the chain from the chapter-6 start
    start = int(grid.bin(cg.thesis.state_si(cg.thesis.WALK_START_STATE)))
    w = cg.walk(jax.random.PRNGKey(0), table, probs[-1], vi.policy[-1], start,
                16 if args.tiny else 200, 200 if args.tiny else 20000)
    steps, fell = np.asarray(w.steps), np.asarray(w.fell)
    # censored geometric MLE: steps walked / falls seen (inf when no walker fell)
    mle = steps.sum() / fell.sum() if fell.any() else float("inf")
    print(f"chain walks at sigma {sigmas[-1] * 100:.2f} cm: {int(fell.sum())} of {steps.size} "
          f"fell, MFPT estimate {mle:.4g} steps (QSD: {rows[-1][1]:.4g})")
    return {"mfpt": rows}


if __name__ == "__main__":
    main()
