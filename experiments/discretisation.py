"""Beyond the thesis: nearest vs simplex transitions, strided and fitted grids (convergence study).

Thin script over :mod:`compassgait.experiments.discretisation` (``--quick``, ``--tiny``,
``--set KEY=VALUE``, ``--out DIR``; ``--help`` lists them).
"""

from compassgait.experiments.discretisation import main

if __name__ == "__main__":
    main()
