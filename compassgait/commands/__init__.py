"""CLI subcommands (one module per group); helpers shared by more than one of them."""

INTERPOLATIONS = ("nearest", "simplex", "simplex_x1_nearest")
"""``--interpolation`` choices of ``solve`` and ``walk``: compassgait.mdp.interpolation.RULES
without multilinear, spelled out so that the parser does not import jax."""


def check_chain_lookup(args) -> str:
    """The ``--chain-lookup`` choice of ``walk`` and ``solve``, refused where it has no
    meaning: ``successor`` needs an interpolated operator (with nearest weights it is the
    vertex chain)."""
    rule = getattr(args, "chain_lookup", "vertex")
    if rule == "successor" and getattr(args, "interpolation", "nearest") == "nearest":
        raise ValueError("--chain-lookup successor: needs --interpolation simplex or "
                         "simplex_x1_nearest (with nearest weights it is the vertex chain)")
    return rule
