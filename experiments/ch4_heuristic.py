"""Chapter 4: selection pressure (Fig. 4.4-4.11), the tuned heuristic against GA points

Thin script over :mod:`compassgait.experiments.ch4_heuristic` (``--quick``, ``--set KEY=VALUE``,
``--out DIR``; ``--help`` lists them).
"""

from compassgait.experiments.ch4_heuristic import main

if __name__ == "__main__":
    main()
