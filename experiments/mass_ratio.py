"""Beyond the thesis: GA frontier and gain profile across leg-to-hip mass ratios (shim over
:mod:`compassgait.experiments.mass_ratio`)."""

from compassgait.experiments.mass_ratio import main

if __name__ == "__main__":
    main()
