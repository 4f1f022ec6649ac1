"""One arena as a Gymnasium environment."""

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lfrl import _lfrl
from lfrl._seeds import checked_seed


def observation_space(laser_range):
    """``Box(28)`` float32: ranges in [0, laser_range], heading in [-pi, pi], goal distance in
    [0, 141.42] (the diagonal of the largest arena), minimum range in [0, laser_range], its index in [0, 23]."""
    low, high = _lfrl.observation_bounds(laser_range)
    return spaces.Box(np.array(low, dtype=np.float32), np.array(high, dtype=np.float32), dtype=np.float32)


class LfrlEnv(gym.Env):
    """A TurtleBot3 Burger in an arena: ``Box(28)`` raw observations, ``Discrete(5)`` actions
    (0 turns left fastest, 2 goes straight, 4 turns right fastest), 5 Hz.

    ``terminated``: the robot collided (or, with ``end_at_goal=True``, reached the goal).
    ``truncated``: the step limit (the arena's, 500 in the ROBOTIS stages) was reached without
    terminating. A reached goal is replaced at once by a new one and the episode goes on, as in
    ROBOTIS; ``info["goal_reached"]`` says so. ``info`` also has ``pose`` ([x, y, yaw], m and
    rad), ``goal`` ([x, y]), ``collision`` and ``steps``.

    ``reset(seed=s)`` gives the episode ``lfrl rollout --seed s`` plays; ``reset()`` goes on with
    the RNG stream and keeps the goal (ROBOTIS' reset). The first ``reset()`` without a seed uses
    the constructor's ``seed``, or a random one when that is None.

    ``render_mode="rgb_array"``: ``render()`` returns a top-down picture of the arena, the robot,
    its 24 beams and the current goal as a ``(840, 1040, 3)`` uint8 array (the drawing of ``lfrl
    arenas --render``, with the episode's state on it).

    Keywords are the simulator settings of ``lfrl train``'s ``[sim]``: ``laser_range`` (m),
    ``laser_noise`` (the noise's standard deviation, m), ``step_limit``, ``end_at_goal``,
    ``random_first_goal``, ``waypoints`` (the waypoint mode: the heading and distance point at
    the next waypoint of the shortest path on the static map and give the path's length, as
    ``lfrl train --waypoints``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(self, arena="env2", *, seed=None, render_mode=None, **sim):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not supported: use None or 'rgb_array'")
        if not isinstance(arena, str):
            arena = str(arena)  # a pathlib.Path
        self._seed = checked_seed(seed)
        self._sim = _lfrl.Sim(arena, **sim)
        self._seeded = False
        self.render_mode = render_mode
        self.arena = self._sim.arena_name
        self.observation_space = observation_space(self._sim.laser_range)
        self.action_space = spaces.Discrete(_lfrl.N_ACTIONS)

    @property
    def step_limit(self):
        """Steps after which an episode is truncated."""
        return self._sim.step_limit

    def reset(self, *, seed=None, options=None):
        seed = checked_seed(seed)
        super().reset(seed=seed)
        if seed is None and not self._seeded:
            seed = self._seed if self._seed is not None else int(self.np_random.integers(2**63))
        self._seeded = True
        return self._sim.reset(seed)

    def step(self, action):
        return self._sim.step(action)

    def render(self):
        """The frame now as an ``(840, 1040, 3)`` uint8 array with ``render_mode="rgb_array"``;
        None (with Gymnasium's warning) without a render mode."""
        if self.render_mode is None:
            gym.logger.warn("render() was called without a render mode: make the environment with render_mode='rgb_array'")
            return None
        return self._sim.render()


def make(arena="env2", *, seed=None, **kwargs):
    """An :class:`LfrlEnv` of ``arena``: a built-in name (``lfrl.ARENAS``) or an arena TOML file."""
    return LfrlEnv(arena, seed=seed, **kwargs)
