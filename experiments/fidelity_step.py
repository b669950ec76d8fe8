"""Effect of each appendix-code defect (digest §6) on one walking step.

Thin script over :mod:`compassgait.experiments.fidelity_step` (``--quick``, ``--set KEY=VALUE``,
``--out DIR``; ``--help`` lists them).
"""

from compassgait.experiments.fidelity_step import main

if __name__ == "__main__":
    main()
