"""Claims audit (issue 12): thesis numbers under text vs appendix mechanics and settings.

Thin script over :mod:`compassgait.experiments.claims` (``--quick``, ``--tiny``,
``--set KEY=VALUE``, ``--out DIR``; ``--help`` lists them).
"""

from compassgait.experiments.claims import main

if __name__ == "__main__":
    main()
