"""The thesis experiments (chapters 3-6 and beyond) as importable modules.

Each module has ``CONFIG``, ``QUICK``, ``TINY`` and ``main(argv) -> dict``; the scripts in the
repository's ``experiments/`` folder are thin shims over them.
"""


__all__ = [
    "ch3_genetic", "ch4_heuristic", "ch5_robustness", "ch6_walking", "claims", "discretisation",
    "env_baselines", "evosax_compare", "fidelity_step", "mass_ratio", "state_sensitivity",
]
