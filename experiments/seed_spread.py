"""Run-to-run spread of chapters 3 and 4's headline numbers over GA seeds.

Thin script over :mod:`compassgait.experiments.seed_spread` (``--quick``, ``--set KEY=VALUE``,
``--out DIR``; ``--help`` lists them).
"""

from compassgait.experiments.seed_spread import main

if __name__ == "__main__":
    main()
