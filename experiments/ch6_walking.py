"""Chapter 6: the hierarchical walking controller — learned, walked (chain and closed loop) and

Thin script over :mod:`compassgait.experiments.ch6_walking` (``--quick``, ``--set KEY=VALUE``,
``--out DIR``; ``--help`` lists them).
"""

from compassgait.experiments.ch6_walking import main

if __name__ == "__main__":
    main()
