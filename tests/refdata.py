"""Loading the reference data copied into tests/data (see tests/data/README.md)."""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

import numpy as np

DATA = Path(__file__).parent / "data"


@cache
def load(name: str) -> dict:
    return json.loads((DATA / name).read_text())


def drake() -> dict:
    return load("drake_compass_gait.json")


def octave() -> dict:
    return load("octave_swing_cases.json")


def drake_to_thesis(x, slope: float = 0.0) -> np.ndarray:
    """Drake [stance, swing, stancedot, swingdot] (absolute, clockwise from vertical) -> thesis
    acrobot q in the ramp frame, per the file's ``mapping_to_thesis_acrobot_coordinates``
    (theta1 = pi/2 - stance, theta2 = pi + stance - swing, theta1dot = -stancedot,
    theta2dot = stancedot - swingdot) plus the ramp rotation theta1 += slope."""
    st, sw, std, swd = x
    return np.array([np.pi / 2 - st + slope, np.mod(np.pi + st - sw, 2 * np.pi), -std, std - swd])


def angle_diff(a, b):
    return np.abs(np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b)))))
