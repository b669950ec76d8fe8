"""Beyond the thesis: sensitivity of the heuristic bounds to the initial state (shim over
:mod:`compassgait.experiments.state_sensitivity`)."""

from compassgait.experiments.state_sensitivity import main

if __name__ == "__main__":
    main()
