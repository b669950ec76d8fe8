"""The RL environment at work: random, VI and evosax ES policies (shim over
:mod:`compassgait.experiments.env_baselines`)."""

from compassgait.experiments.env_baselines import main

if __name__ == "__main__":
    main()
