"""Chapter 3 (and Fig. 4.1-4.3, 4.12): the GA data-collection sweep on the Table 3.2 box.

Thin script over :mod:`compassgait.experiments.ch3_genetic` (``--quick``, ``--set KEY=VALUE``,
``--out DIR``; ``--help`` lists them).
"""

from compassgait.experiments.ch3_genetic import main

if __name__ == "__main__":
    main()
