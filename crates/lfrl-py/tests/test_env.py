"""LfrlEnv: Gymnasium's checker, spaces, info, the rollout comparison, registration."""

import json
import subprocess
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import lfrl
from conftest import REPO


@pytest.mark.parametrize("arena", lfrl.ARENAS)
def test_check_env_passes_on_every_builtin_arena(arena):
    env = lfrl.make(arena, seed=1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a checker warning fails the test too
        check_env(env, skip_render_check=True)
    assert env.observation_space.shape == (28,) and env.observation_space.dtype == np.float32
    assert env.action_space == gym.spaces.Discrete(5)


def test_the_builtin_arenas_are_the_four_stages_three_tests_and_the_office():
    assert sorted(lfrl.ARENAS) == ["env1", "env2", "env3", "env4", "office", "test1", "test2", "test3"]


def test_gymnasium_make_gives_every_builtin_arena_and_files(tmp_path):
    for arena in lfrl.ARENAS:
        env = gym.make(f"lfrl/{arena}-v0")
        assert env.unwrapped.arena == arena
        obs, info = env.reset(seed=0)
        assert env.observation_space.contains(obs)
    path = tmp_path / "mine.toml"
    path.write_text((REPO / "arenas" / "env1.toml").read_text().replace('name = "env1"', 'name = "mine"'))
    env = gym.make("lfrl/arena-v0", arena=str(path))
    assert env.unwrapped.arena == "mine"
    check_env(env.unwrapped, skip_render_check=True)


def test_module_prefix_form_imports_lfrl():
    env = gym.make("lfrl:lfrl/env3-v0", step_limit=7)
    assert env.unwrapped.step_limit == 7


def heading_policy(obs):
    """Turn toward the goal: the action whose turn rate best matches the heading (obs[24])."""
    return int(np.clip(np.round(2 - obs[24] / (np.pi / 8)), 0, 4))


def play(env, seed, policy, steps):
    """One episode in Python: the actions, and one record per step like rollout's lines."""
    obs, info = env.reset(seed=seed)
    lines = [{"obs": obs, "pose": info["pose"], "goal": info["goal"]}]
    actions = []
    for _ in range(steps):
        action = policy(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        actions.append(action)
        lines.append(
            {
                "obs": obs,
                "pose": info["pose"],
                "goal": info["goal"],
                "reward": reward,
                "terminated": terminated,
                "truncated": truncated,
                "goal_reached": info["goal_reached"],
            }
        )
        if terminated or truncated:
            break
    return actions, lines


def rollout(lfrl_bin, arena, seed, actions, *flags):
    out = subprocess.run(
        [str(lfrl_bin), "rollout", "--env", str(arena), "--seed", str(seed), "--actions", ",".join(map(str, actions)), *flags],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return [json.loads(line) for line in out.splitlines()]


def assert_same(python_lines, cli_lines):
    assert len(python_lines) == len(cli_lines)
    for t, (py, cli) in enumerate(zip(python_lines, cli_lines)):
        assert cli["t"] == t
        # rollout prints each f32 as the shortest decimal that reads back to it: compare bits.
        for key in ("obs", "pose", "goal"):
            assert np.array_equal(py[key], np.array(cli[key], dtype=np.float32)), (t, key)
        if t > 0:
            assert np.float32(py["reward"]) == np.float32(cli["reward"]), t
            assert (py["terminated"], py["truncated"]) == (cli["terminated"], cli["truncated"]), t
            assert py["goal_reached"] == cli.get("goal_reached", False), t


@pytest.mark.parametrize("arena", lfrl.ARENAS)
def test_random_actions_give_the_observations_rollout_prints(lfrl_bin, arena):
    rng = np.random.default_rng(7)
    env = lfrl.make(arena)
    actions, lines = play(env, 11, lambda _obs: int(rng.integers(5)), 400)
    assert_same(lines, rollout(lfrl_bin, arena, 11, actions))


def test_goals_noise_and_step_limit_match_rollout(lfrl_bin):
    # Laser noise draws from the episode RNG, goals respawn from it: both must follow the seed.
    env = lfrl.make("env1", laser_noise=0.01, step_limit=300)
    actions, lines = play(env, 5, heading_policy, 300)
    assert sum(line.get("goal_reached", False) for line in lines) >= 2, "the heading policy should reach goals"
    assert lines[-1]["truncated"] or lines[-1]["terminated"]
    assert_same(lines, rollout(lfrl_bin, "env1", 5, actions, "--laser-noise", "0.01", "--step-limit", "300"))


def test_the_waypoint_mode_matches_rollout_and_reaches_goals_behind_walls(lfrl_bin, tmp_path):
    # Steering by the waypoint's heading alone takes the robot from room to room in the office
    # (its walking person left out: the planner knows only the static map).
    office = (REPO / "arenas" / "office.toml").read_text()
    path = tmp_path / "still-office.toml"
    path.write_text(office[: office.index("[[moving]]")].replace('name = "office"', 'name = "still-office"'))
    env = lfrl.make(path, waypoints=True)
    obs, _ = env.reset(seed=4)
    direct, _ = lfrl.make(path).reset(seed=4)
    assert np.array_equal(obs[:24], direct[:24]) and obs[25] >= direct[25], "the path is never shorter"
    actions, lines = play(env, 4, heading_policy, 500)
    assert sum(line.get("goal_reached", False) for line in lines) >= 2, "the waypoints lead to goals"
    assert_same(lines, rollout(lfrl_bin, path, 4, actions, "--waypoints"))


def test_an_arena_file_matches_rollout(lfrl_bin, tmp_path):
    path = tmp_path / "walls.toml"
    path.write_text((REPO / "arenas" / "env4.toml").read_text().replace('name = "env4"', 'name = "walls"'))
    rng = np.random.default_rng(3)
    actions, lines = play(lfrl.make(path), 2, lambda _obs: int(rng.integers(5)), 200)
    assert_same(lines, rollout(lfrl_bin, path, 2, actions))


def test_seeds_reproduce_and_unseeded_resets_go_on():
    a, b = lfrl.make("env2", seed=4, laser_noise=0.01), lfrl.make("env2", laser_noise=0.01)
    obs_a, _ = a.reset()
    obs_b, _ = b.reset(seed=4)
    assert np.array_equal(obs_a, obs_b)
    # An unseeded reset continues the RNG stream: the noise differs from the seeded episode's.
    for env in (a, b):
        for _ in range(3):
            env.step(2)
    again_a, _ = a.reset()
    again_b, _ = b.reset()
    assert np.array_equal(again_a, again_b)
    assert not np.array_equal(again_a, obs_a)


def test_terminated_on_collision_truncated_on_the_step_limit():
    env = lfrl.make("env1", step_limit=20)
    env.reset(seed=0)
    for t in range(1, 21):
        _, _, terminated, truncated, info = env.step(1)  # a slow left circle: no wall within 20 steps
        assert not terminated
        assert truncated == (t == 20)
        assert info["steps"] == t
    env = lfrl.make("env1")
    env.reset(seed=0)
    # Straight on at 0.15 m/s: the goal at (0.6, 0) after ~3 s, then the wall at x = 1.85.
    rewards, terminated, info = [], False, {}
    while not terminated:
        _, reward, terminated, truncated, info = env.step(2)
        rewards.append(reward)
        assert not truncated
    assert info["collision"] and rewards[-1] == -200.0  # env1's collision reward
    assert 200.0 in rewards  # the goal on the way


def test_info_has_pose_goal_and_goal_reached():
    env = lfrl.make("env2", seed=0)
    obs, info = env.reset()
    assert set(info) >= {"pose", "goal"}
    assert np.array_equal(info["goal"], np.array([0.6, 0.0], dtype=np.float32))
    _, _, _, _, info = env.step(2)
    assert set(info) >= {"pose", "goal", "goal_reached", "collision"}
    assert info["pose"][0] > 0.0 and info["goal_reached"] is False
