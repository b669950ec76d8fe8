"""Chapter 6 on the continuous model: the weight sweep walked by the true walker (the headline).

Thin script over :mod:`compassgait.experiments.continuous` (``--quick``, ``--set KEY=VALUE``,
``--out DIR``; ``--help`` lists them).
"""

from compassgait.experiments.continuous import main

if __name__ == "__main__":
    main()
