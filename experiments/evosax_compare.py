"""evosax CMA-ES beside the GA on the same cost and budget (shim over
:mod:`compassgait.experiments.evosax_compare`)."""

from compassgait.experiments.evosax_compare import main

if __name__ == "__main__":
    main()
