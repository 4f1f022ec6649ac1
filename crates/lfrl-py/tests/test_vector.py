"""VectorEnv: spaces and shapes, Gymnasium's next-step autoreset, seeds, threads."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import lfrl


def test_shapes_dtypes_and_spaces():
    env = lfrl.VectorEnv("env2", num_envs=6, seed=0)
    assert env.num_envs == 6 and env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert env.single_observation_space.shape == (28,) and env.single_action_space == gym.spaces.Discrete(5)
    obs, info = env.reset()
    assert obs.shape == (6, 28) and obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert info["pose"].shape == (6, 3) and info["goal"].shape == (6, 2)
    obs, rewards, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs.shape == (6, 28) and obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert rewards.shape == (6,) and rewards.dtype == np.float64
    assert terminated.dtype == np.bool_ and truncated.dtype == np.bool_ and terminated.shape == (6,)
    for key in ("pose", "goal", "goal_reached", "collision"):
        assert info[key].shape[0] == 6 and info[f"_{key}"].all()


def test_matches_gymnasiums_own_sync_vector_env_through_many_autoresets():
    # SyncVectorEnv of single LfrlEnvs in next-step mode is Gymnasium's definition of the
    # semantics; 700 random steps of 500-step episodes include collisions and truncations.
    n, steps = 5, 700
    ours = lfrl.VectorEnv("env2", num_envs=n, laser_noise=0.01)
    reference = SyncVectorEnv(
        [lambda: lfrl.make("env2", laser_noise=0.01) for _ in range(n)], autoreset_mode=AutoresetMode.NEXT_STEP
    )
    obs, _ = ours.reset(seed=100)
    ref_obs, _ = reference.reset(seed=100)
    assert np.array_equal(obs, ref_obs)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(steps):
        actions = rng.integers(0, 5, size=n)
        got = ours.step(actions)
        want = reference.step(actions)
        for a, b in zip(got[:4], want[:4]):
            assert np.array_equal(a, b)
        for key in ("pose", "goal", "goal_reached", "_goal_reached", "collision", "_collision"):
            assert np.array_equal(got[4][key], want[4][key]), key
        ends += int(got[2].sum() + got[3].sum())
    assert ends >= n, "the episodes should have ended (and been reset) several times"


def test_the_step_after_an_episode_ends_resets_it():
    env = lfrl.VectorEnv("env1", num_envs=3, seed=9, step_limit=4)
    first, _ = env.reset()
    for t in range(1, 5):
        obs, rewards, terminated, truncated, info = env.step(np.full(3, 1))
        assert not terminated.any() and truncated.all() == (t == 4)
    obs, rewards, terminated, truncated, info = env.step(np.full(3, 4))  # actions ignored
    assert np.array_equal(obs, first)  # the start pose, the goal kept (env1's first goal)
    assert (rewards == 0).all() and not terminated.any() and not truncated.any()
    assert not info["_goal_reached"].any() and not info["_collision"].any()
    assert np.array_equal(info["pose"], np.zeros((3, 3), dtype=np.float32))
    obs, rewards, _, _, info = env.step(np.full(3, 2))  # stepping again
    assert (rewards != 0).all() and info["_goal_reached"].all()


def test_seeds_of_each_environment_are_the_single_envs_ones():
    env = lfrl.VectorEnv("env3", num_envs=4, laser_noise=0.02)
    obs, _ = env.reset(seed=[8, 3, 8, 1])
    assert np.array_equal(obs[0], obs[2]) and not np.array_equal(obs[0], obs[1])
    actions = np.array([0, 1, 2, 3])
    for _ in range(10):
        obs, *_ = env.step(actions)
    single = lfrl.make("env3", laser_noise=0.02)
    single.reset(seed=3)
    for _ in range(10):
        single_obs, *_ = single.step(1)
    assert np.array_equal(obs[1], single_obs)
    again = lfrl.VectorEnv("env3", num_envs=4, seed=20, laser_noise=0.02)
    a, _ = again.reset()
    b, _ = again.reset(seed=20)
    assert np.array_equal(a, b)


def test_results_do_not_depend_on_the_thread_count():
    results = []
    for threads in (1, 2, 3):
        env = lfrl.VectorEnv("env4", num_envs=33, seed=5, num_threads=threads, laser_noise=0.01)
        env.reset()
        rng = np.random.default_rng(1)
        for _ in range(120):
            out = env.step(rng.integers(0, 5, size=33))
        results.append(out)
    for other in results[1:]:
        for a, b in zip(results[0][:4], other[:4]):
            assert np.array_equal(a, b)


def test_make_vec_gives_the_rust_vector_env():
    env = gym.make_vec("lfrl/env2-v0", num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(env.unwrapped, lfrl.VectorEnv) and env.num_envs == 3
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3, 28)


def test_actions_of_other_integer_dtypes_and_lists_are_taken():
    env = lfrl.VectorEnv("env2", num_envs=3, seed=0)
    env.reset()
    for actions in ([2, 2, 2], np.array([2, 2, 2], dtype=np.uint8), np.array([2, 2, 2], dtype=np.int32)):
        obs, *_ = env.step(actions)
        assert obs.shape == (3, 28)
    strided = np.array([2, 0, 2, 0, 2, 0])[::2]  # not contiguous
    env.step(strided)


@pytest.mark.parametrize("n", [1, 64])
def test_one_or_many_environments(n):
    env = lfrl.VectorEnv("env2", num_envs=n, seed=0)
    env.reset()
    obs, *_ = env.step(np.full(n, 2))
    assert obs.shape == (n, 28) and np.array_equal(obs[0], obs[-1])
