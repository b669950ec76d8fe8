"""CLI subcommands (one module per group) and the helpers more than one of them uses.

Pattern (every subcommand): ``register(sub)`` adds the parser and sets ``func`` (the work) and
``check`` (argument validation: plain Python and NumPy, no JAX). :func:`compassgait.cli.main`
calls ``check`` first, so a bad argument is refused in a fraction of a second, then sets up
JAX (cores, float64, the compile cache) and calls ``func``. A new option: ``add_argument``
with its default and unit in the help text, and its validation in the command's ``check``.
Modules here import JAX-dependent code inside ``func`` only.
"""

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


def add_stride(p, default: list[int], note: str) -> None:
    """``--stride``: one integer (every axis) or four (X1..X4), the same for every command."""
    p.add_argument("--stride", type=int, nargs="+", default=default, metavar="N",
                   help="keep every N-th value of each Table 5.1 grid axis: one integer for "
                        "all four axes or four (X1 X2 X3 X4), each >= 1 and <= the axis length "
                        f"- 1 (1 = the full grid; {note}; default %(default)s)")


def check_stride(stride) -> list[int]:
    """``--stride`` as four per-axis integers (ValueError naming the axis and its range)."""
    from compassgait import thesis
    from compassgait._validate import require_number

    if len(stride) not in (1, 4):
        raise ValueError(f"--stride {' '.join(map(str, stride))}: give 1 or 4 integers")
    lengths = [len(a) for a in thesis.grid_axes_si()]  # Table 5.1 axis lengths
    per_axis = list(stride) * 4 if len(stride) == 1 else list(stride)
    for i, (s, n) in enumerate(zip(per_axis, lengths, strict=True)):
        require_number(f"--stride[X{i + 1}]", s, lo=1, hi=n - 1, integer=True)
    return per_axis


__all__ = ["INTERPOLATIONS", "add_stride", "check_chain_lookup", "check_stride"]
