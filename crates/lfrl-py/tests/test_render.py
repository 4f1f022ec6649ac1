"""render_mode="rgb_array": Gymnasium's checker with rendering, and the frame's content."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import lfrl

# The picture's colours (lfrl-render's style): the robot, the scan, the goal.
GREEN = (44, 160, 44)
ORANGE = (255, 127, 14)
RED = (214, 39, 40)
# The map is the left part of the picture, the legend (with swatches of the same colours) the right.
MAP_WIDTH = 1040 - 270


def mask(frame, colour):
    """Where the map shows exactly `colour`."""
    return np.all(frame[:, :MAP_WIDTH] == np.array(colour, dtype=np.uint8), axis=-1)


def centroid(frame, colour):
    rows, cols = np.nonzero(mask(frame, colour))
    return np.array([cols.mean(), rows.mean()])


@pytest.mark.parametrize("arena", lfrl.ARENAS)
def test_check_env_with_rendering_passes_on_every_builtin_arena(arena):
    # Through gymnasium.make, so the environment has a spec and the checker tries every mode.
    env = gym.make(f"lfrl/{arena}-v0", render_mode="rgb_array").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env)
    assert "rgb_array" in env.metadata["render_modes"]


def test_gymnasium_make_renders_frames():
    env = gym.make("lfrl/env2-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (840, 1040, 3) and frame.dtype == np.uint8
    for colour in (GREEN, ORANGE, RED):
        assert mask(frame, colour).sum() > 50, f"no {colour} on the map: robot, scan and goal are drawn"


def test_the_robot_is_drawn_where_it_is():
    env = lfrl.make("env1", seed=0, render_mode="rgb_array")
    _, info = env.reset(seed=0)
    before, pose_before = env.render(), info["pose"]
    for _ in range(8):
        _, _, terminated, truncated, info = env.step(2)  # straight ahead
        assert not (terminated or truncated)
    after, pose_after = env.render(), info["pose"]
    moved_m = pose_after[:2] - pose_before[:2]
    assert np.hypot(*moved_m) > 0.2
    moved_px = centroid(after, GREEN) - centroid(before, GREEN)
    # Image rows grow downwards; one scale on both axes (a square view).
    direction_m = moved_m / np.hypot(*moved_m)
    direction_px = np.array([moved_px[0], -moved_px[1]]) / np.hypot(*moved_px)
    assert np.dot(direction_m, direction_px) > 0.95, (moved_m, moved_px)
    scale = np.hypot(*moved_px) / np.hypot(*moved_m)
    assert 50 < scale < 300, f"{scale} px/m"
    assert not np.array_equal(before, after)


def test_the_same_state_gives_the_same_frame():
    frames = []
    for _ in range(2):
        env = lfrl.make("env4", seed=5, render_mode="rgb_array")
        env.reset(seed=5)
        for action in [0, 2, 2, 4, 1]:
            env.step(action)
        frames.append(env.render())
    assert np.array_equal(frames[0], frames[1])


def test_render_without_a_render_mode_returns_none():
    env = lfrl.make("env2")
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert env.render() is None
