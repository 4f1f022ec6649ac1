"""Bad input raises Python exceptions with clear messages; nothing panics."""

import numpy as np
import pytest

import lfrl


def test_an_unknown_arena_names_the_builtins_and_the_nearest():
    with pytest.raises(ValueError, match=r"evn2.*env1, env2.*did you mean `env2`"):
        lfrl.make("evn2")
    with pytest.raises(ValueError, match="unknown arena"):
        lfrl.VectorEnv("nowhere", num_envs=2)


def test_a_missing_or_invalid_arena_file_names_it(tmp_path):
    with pytest.raises(OSError, match="missing.toml"):
        lfrl.make(str(tmp_path / "missing.toml"))
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\nstep_limit = "many"\n')
    with pytest.raises(ValueError, match=r"bad.toml.*line 2"):
        lfrl.make(bad)


@pytest.mark.parametrize("action", [5, -1, 2**40])
def test_an_action_outside_0_to_4(action):
    env = lfrl.make("env2", seed=0)
    env.reset()
    with pytest.raises(ValueError, match=rf"action {action} is out of range: actions are 0..4"):
        env.step(action)


def test_a_non_integer_action():
    env = lfrl.make("env2", seed=0)
    env.reset()
    with pytest.raises(TypeError, match="integer"):
        env.step(2.5)
    with pytest.raises(OverflowError):
        env.step(2**80)


def test_vector_step_wrong_dtype_shape_or_value():
    env = lfrl.VectorEnv("env2", num_envs=4, seed=0)
    env.reset()
    with pytest.raises(TypeError, match="actions must be integers.*got dtype float64"):
        env.step(np.zeros(4))
    with pytest.raises(TypeError, match="got dtype bool"):
        env.step(np.zeros(4, dtype=bool))
    with pytest.raises(ValueError, match=r"shape \(4,\), one per environment, got \(3,\)"):
        env.step(np.zeros(3, dtype=np.int64))
    with pytest.raises(ValueError, match=r"got \(4, 1\)"):
        env.step(np.zeros((4, 1), dtype=np.int64))
    with pytest.raises(ValueError, match=r"actions\[2\] = 7 is out of range: actions are 0..4"):
        env.step(np.array([0, 1, 7, 2]))
    with pytest.raises(ValueError, match=r"actions\[1\] = 18446744073709551615 is out of range"):
        env.step(np.array([0, 2**64 - 1, 1, 2], dtype=np.uint64))
    with pytest.raises(ValueError, match=r"actions\[0\] = -3 is out of range"):
        env.step(np.array([-3, 0, 0, 0], dtype=np.int8))
    # A refused step stepped nothing: the next good one is the first.
    obs, _, _, _, info = env.step(np.full(4, 2))
    assert np.all(info["pose"][:, 0] == np.float32(0.03))


def test_the_rust_layer_refuses_what_the_python_layer_would():
    sim = lfrl._lfrl.VecSim("env2", 2)
    with pytest.raises(TypeError):
        sim.step(np.zeros(2, dtype=np.float32))
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        sim.step(np.zeros(5, dtype=np.int64))
    with pytest.raises(ValueError, match="one seed"):
        sim.reset([None])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"step_limit": 0}, "step_limit must be at least 1"),
        ({"laser_range": 0.1}, "laser_range"),
        ({"laser_noise": -1.0}, "laser_noise_std"),
        ({"render_mode": "human"}, "render_mode .human. is not supported: use None or .rgb_array."),
    ],
)
def test_bad_settings(kwargs, match):
    with pytest.raises(ValueError, match=match):
        lfrl.make("env2", **kwargs)


def test_bad_seeds_and_sizes():
    with pytest.raises(ValueError, match=r"seed must be in \[0, 2\*\*64\), got -1"):
        lfrl.make("env2", seed=-1)
    with pytest.raises(TypeError, match="seed must be an int"):
        lfrl.make("env2").reset(seed="1")
    with pytest.raises(ValueError, match="num_envs must be in 1..=65536, got 0"):
        lfrl.VectorEnv("env2", num_envs=0)
    with pytest.raises(ValueError, match="num_threads must be in"):
        lfrl.VectorEnv("env2", num_envs=2, num_threads=0)
    with pytest.raises(ValueError, match="reset needs 3 seeds"):
        lfrl.VectorEnv("env2", num_envs=3).reset(seed=[1, 2])
