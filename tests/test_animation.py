"""Step trajectory recording and the walk animation/plot (small)."""

import numpy as np
from PIL import Image

from compassgait import thesis
from compassgait.analysis.animation import (
    animate_walk,
    plot_state_trajectory,
    walk_world_trajectory,
)
from compassgait.control.action import Action, stack_actions
from compassgait.model.kinematics import section_state
from compassgait.model.params import ModelParams
from compassgait.step import step
from compassgait.trajectory import step_trajectory

PARAMS = ModelParams(max_step_time=1.5)
X0 = thesis.state_si(thesis.WALK_START_STATE)
ACT = Action.ramped(np.deg2rad(27.5), 3.0)


def test_trajectory_ends_at_the_steps_crossing():
    h = 0.01
    tr = step_trajectory(PARAMS, X0, ACT, h)
    out = step(PARAMS, X0, ACT, np.array([h]), track_convergence=False)
    act = np.asarray(tr.active)
    assert bool(tr.crossed) and not bool(out.fallen[0])
    last = np.asarray(tr.q)[act][-1]
    # same per-example functions as step: identical to round-off
    np.testing.assert_allclose(np.asarray(section_state(PARAMS, last)),
                               np.asarray(out.next_state[0]), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(act.sum() * PARAMS.dt, float(out.duration[0]), rtol=1e-12)
    # after the crossing the recorded state is frozen
    assert np.all(np.asarray(tr.q)[~act] == last)


def test_animation_and_plot_files(tmp_path):
    out = step(PARAMS, X0, ACT, np.array([0.0]), track_convergence=False)
    xs = np.stack([X0, np.asarray(out.next_state[0])])
    acts = stack_actions([ACT, ACT])
    hs = np.array([0.0, 0.005])
    w = walk_world_trajectory(PARAMS, xs, hs, acts)
    # step 1's stance foot = trailing foot + (X2, -X1) of its pre-impact state
    np.testing.assert_allclose(w["footholds"][1], [X0[1], -X0[0]])
    np.testing.assert_allclose(w["footholds"][2], w["footholds"][1] + [xs[1, 1], -xs[1, 0]])
    gif = animate_walk(tmp_path / "walk.gif", PARAMS, xs, hs, acts, fps=10)
    with Image.open(gif) as im:
        assert im.n_frames >= 5
    png = plot_state_trajectory(tmp_path / "traj.png", PARAMS, xs, hs, acts)
    assert png.stat().st_size > 1000
