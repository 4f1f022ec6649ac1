"""stable-baselines3: its env checker on every arena, model files as SB3 DQNs and back, and an
SB3 DQN trained on lfrl/env2-v0 that reaches goals and is evaluated by `lfrl eval`."""

import json
import subprocess

import gymnasium as gym
import numpy as np
import pytest

import lfrl

# CI installs torch and stable-baselines3 (.ci/run): these tests run there.
torch = pytest.importorskip("torch")
sb3 = pytest.importorskip("stable_baselines3")
from lfrl.sb3 import load_dqn, save_dqn  # noqa: E402


def run(lfrl_bin, *args):
    return subprocess.run([str(lfrl_bin), *map(str, args)], check=True, capture_output=True, text=True).stdout


@pytest.mark.parametrize("arena", lfrl.ARENAS)
def test_sb3_check_env_passes_on_every_arena(arena):
    from stable_baselines3.common.env_checker import check_env

    check_env(lfrl.make(arena, seed=0), warn=True, skip_render_check=True)


@pytest.fixture(scope="module")
def private(lfrl_bin, tmp_path_factory):
    folder = tmp_path_factory.mktemp("sb3")
    path = folder / "env2.st"
    run(lfrl_bin, "train", "--env", "env2", "--steps", "3000", "--seed", "2", "--out", path, "-q", "--run-dir", folder / "run")
    return path


def test_load_dqn_acts_as_the_file_on_raw_observations(private):
    env = lfrl.make("env2", seed=0)
    dqn = load_dqn(private, env, seed=0)
    numpy_model = lfrl.load_model(private, backend="numpy")
    obs, _ = env.reset(seed=4)
    for _ in range(100):
        expected = numpy_model(obs)
        with torch.no_grad():
            q = dqn.q_net(torch.as_tensor(obs[None, :])).numpy()[0]
        np.testing.assert_allclose(q, expected, rtol=1e-5, atol=1e-5)
        action, _ = dqn.predict(obs, deterministic=True)
        assert int(action) == int(np.argmax(expected))
        obs, _, terminated, truncated, _ = env.step(int(action))
        if terminated or truncated:
            obs, _ = env.reset()
    with torch.no_grad():
        for a, b in zip(dqn.q_net.parameters(), dqn.q_net_target.parameters()):
            assert torch.equal(a, b), "the target network starts as the file's"


def test_load_dqn_refuses_other_layer_sizes(private):
    with pytest.raises(ValueError, match="hidden sizes are \\[64, 64\\]"):
        load_dqn(private, lfrl.make("env2"), policy_kwargs={"net_arch": [32]})


def test_an_sb3_dqn_trained_on_env2_reaches_goals_and_lfrl_eval_takes_it(lfrl_bin, tmp_path):
    env = gym.make("lfrl/env2-v0")
    dqn = sb3.DQN(
        "MlpPolicy",
        env,
        seed=1,
        learning_rate=1e-3,
        buffer_size=50_000,
        learning_starts=1_000,
        batch_size=64,
        train_freq=1,
        target_update_interval=500,
        exploration_fraction=0.3,
        exploration_final_eps=0.02,
        policy_kwargs={"net_arch": [64, 64]},
        device="cpu",
    )
    dqn.learn(total_timesteps=20_000)
    # Greedy, as lfrl eval: training-style episodes (goals respawn) from fixed seeds.
    eval_env = lfrl.make("env2")
    goals = 0
    for seed in range(5):
        obs, _ = eval_env.reset(seed=100 + seed)
        for _ in range(500):
            action, _ = dqn.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = eval_env.step(int(action))
            goals += info["goal_reached"]
            if terminated or truncated:
                break
    assert goals >= 1, "an SB3 DQN of 20,000 steps reaches a goal greedily"
    path = tmp_path / "sb3-env2.st"
    save_dqn(dqn, path, arena="env2", seed=1)
    report = json.loads(run(lfrl_bin, "eval", path, "--env", "env2", "--episodes", "20", "--json"))
    assert report["episodes"] == 20 and 0.0 <= report["success_rate"] <= 1.0
    # The file is the SB3 network: the same greedy actions on raw observations.
    numpy_model = lfrl.load_model(path, backend="numpy")
    obs, _ = eval_env.reset(seed=7)
    for _ in range(50):
        action, _ = dqn.predict(obs, deterministic=True)
        assert int(action) == int(np.argmax(numpy_model(obs)))
        obs, _, terminated, truncated, _ = eval_env.step(int(action))
        if terminated or truncated:
            obs, _ = eval_env.reset()
