"""Chapter 5: robustness value iteration and MFPT vs terrain roughness (Fig. 5.6).

Thin script over :mod:`compassgait.experiments.ch5_robustness` (``--quick``, ``--set KEY=VALUE``,
``--out DIR``; ``--help`` lists them).
"""

from compassgait.experiments.ch5_robustness import main

if __name__ == "__main__":
    main()
