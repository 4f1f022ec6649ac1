"""N environments of one arena, stepped together in Rust: a Gymnasium ``VectorEnv``."""

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from lfrl import _lfrl
from lfrl._seeds import checked_seed
from lfrl.env import observation_space


class VectorEnv(gym.vector.VectorEnv):
    """``num_envs`` environments of ``arena`` (a built-in name or an arena TOML file), each as
    :class:`lfrl.LfrlEnv` would be, stepped in one call on ``num_threads`` threads (None: one
    per core) with the GIL released.

    ``step(actions)`` takes an integer array of shape ``(num_envs,)`` with values in 0..4 and
    returns observations ``(num_envs, 28)`` float32, rewards float64, terminated and truncated
    bool, and an info dict of arrays (``pose``, ``goal``, ``goal_reached``, ``collision`` with
    Gymnasium's ``_key`` masks). Autoreset is Gymnasium 1.x's next-step mode
    (``metadata["autoreset_mode"]``): the step after an environment's episode ended resets it
    (without a seed, as ``LfrlEnv.reset()``) and returns its reset observation, reward 0,
    terminated and truncated false; its action is ignored.

    ``reset(seed=s)`` seeds environment i with ``s + i`` (or takes a list of seeds, one per
    environment); the first ``reset()`` without a seed uses the constructor's ``seed`` the same
    way, or a random one when that is None. Environment i with seed ``s + i`` plays the episode
    ``lfrl.make(arena, seed=s + i)`` does.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, arena="env2", num_envs=1, *, seed=None, num_threads=None, render_mode=None, **sim):
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r} is not supported yet (no render modes so far)")
        if not isinstance(arena, str):
            arena = str(arena)  # a pathlib.Path
        self._seed = checked_seed(seed)
        self._sim = _lfrl.VecSim(arena, num_envs, num_threads=num_threads, **sim)
        self._seeded = False
        self.num_envs = self._sim.num_envs
        self.render_mode = None
        probe = _lfrl.Sim(arena, **sim)
        self.arena = probe.arena_name
        self.single_observation_space = observation_space(probe.laser_range)
        self.single_action_space = spaces.Discrete(_lfrl.N_ACTIONS)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

    def reset(self, *, seed=None, options=None):
        n = self.num_envs
        if seed is None or isinstance(seed, (int, np.integer)):
            base = checked_seed(seed)
            super().reset(seed=base)
            if base is None and not self._seeded:
                base = self._seed if self._seed is not None else int(self.np_random.integers(2**62))
            seeds = [None] * n if base is None else [checked_seed(base + i, "seed + i") for i in range(n)]
        else:
            seeds = [checked_seed(s, f"seed[{i}]") for i, s in enumerate(seed)]
            if len(seeds) != n:
                raise ValueError(f"reset needs {n} seeds (one per environment), got {len(seeds)}")
            super().reset(seed=None)
        self._seeded = True
        return self._sim.reset(seeds)

    def step(self, actions):
        actions = np.asarray(actions)
        if actions.dtype.kind not in "iu":
            raise TypeError(
                f"actions must be integers (int64, as action_space.sample() gives), got dtype {actions.dtype}"
            )
        if actions.shape != (self.num_envs,):
            raise ValueError(f"actions must have shape ({self.num_envs},), one per environment, got {actions.shape}")
        if actions.dtype.kind == "u" and actions.size and actions.max() >= 2**63:
            index = int(actions.argmax())
            raise ValueError(f"actions[{index}] = {actions[index]} is out of range: actions are 0..4")
        # No copy when they are already contiguous int64 (what action_space.sample() gives).
        actions = np.ascontiguousarray(actions, dtype=np.int64)
        return self._sim.step(actions)
