"""The suite's hypothesis profile is the derandomised one (tests/conftest.py)."""

import os

from hypothesis import settings


def test_hypothesis_is_derandomized_by_default():
    if os.environ.get("HYPOTHESIS_PROFILE", "ci") == "ci":
        assert settings.default.derandomize is True
        assert settings.default.deadline is None
