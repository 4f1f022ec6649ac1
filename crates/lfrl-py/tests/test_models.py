"""lfrl.load_model / lfrl.save_model: every kind of file the CLI writes, its Q-values as `lfrl
rollout --model` prints them, round trips, files the CLI takes, clear errors."""

import json
import subprocess
import sys

import numpy as np
import pytest

import lfrl

try:
    import torch  # noqa: F401

    HAS_TORCH = True
except Exception:  # missing, or a CUDA build without its libraries
    HAS_TORCH = False


def run(lfrl_bin, *args):
    return subprocess.run([str(lfrl_bin), *map(str, args)], check=True, capture_output=True, text=True).stdout


@pytest.fixture(scope="session")
def models(lfrl_bin, tmp_path_factory):
    """Files of every kind the CLI writes: privates (one with kept states), a --features model,
    a fused shared model."""
    folder = tmp_path_factory.mktemp("models")
    common = ["--eval-episodes", "0", "--quiet"]
    run(lfrl_bin, "train", "--env", "env1", "--steps", 3000, "--hidden", "32,16", "--seed", 2, "--keep-states", 50,
        "--out", folder / "a.st", "--run-dir", folder / "run-a", *common)
    run(lfrl_bin, "train", "--env", "env3", "--steps", 2000, "--hidden", "32,16", "--seed", 4, "--keep-states", 50,
        "--out", folder / "b.st", "--run-dir", folder / "run-b", *common)
    run(lfrl_bin, "train", "--env", "env2", "--steps", 2000, "--seed", 3, "--features", folder / "a.st",
        "--out", folder / "features.st", "--run-dir", folder / "run-f", *common)
    run(lfrl_bin, "fuse", folder / "a.st", folder / "b.st", "--out", folder / "shared.st", "--samples", 2000,
        "--epochs", 5, "--quiet")
    return folder


def rollout_q(lfrl_bin, model, arena="env2", seed=5, steps=200):
    """The observations and Q-values `lfrl rollout --model` prints."""
    lines = [json.loads(line) for line in run(lfrl_bin, "rollout", "--env", arena, "--model", model, "--seed", seed,
                                              "--steps", steps).splitlines()]
    return np.array([line["obs"] for line in lines], np.float32), np.array([line["q"] for line in lines], np.float32)


@pytest.mark.parametrize("name", ["a.st", "b.st", "features.st", "shared.st"])
def test_load_model_gives_the_q_values_rollout_prints(lfrl_bin, models, name):
    model = lfrl.load_model(models / name, backend="numpy")
    obs, q = rollout_q(lfrl_bin, models / name)
    assert len(obs) > 10
    np.testing.assert_allclose(model(obs), q, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(model(obs[3]), q[3], rtol=1e-5, atol=1e-5)  # one observation


def test_load_model_reads_the_metadata_and_kept_states(models):
    private = lfrl.load_model(models / "a.st", backend="numpy")
    assert private.meta["arena"] == "env1" and private.meta["hidden"] == [32, 16]
    assert private.meta["entries"]["kind"] == "private"
    assert private.meta["obs_spec"]["n_inputs"] == 28 and len(private.meta["obs_spec"]["input_scale"]) == 28
    np.testing.assert_array_equal(private.input_scale, np.array(private.meta["obs_spec"]["input_scale"], np.float32))
    assert private.states.shape == (50, 28) and private.extractor is None
    features = lfrl.load_model(models / "features.st", backend="numpy")
    assert features.layers[0][0].shape == (64, 33) and len(features.extractor) == 3
    assert features.meta["entries"]["features"].endswith("a.st")
    shared = lfrl.load_model(models / "shared.st", backend="numpy")
    assert shared.meta["entries"]["kind"] == "shared" and shared.meta["entries"]["generation"] == "1"
    assert shared.states.shape == (100, 28)


def test_without_torch_the_default_backend_is_numpy_and_torch_says_why(models, monkeypatch):
    # Runs with torch installed too: `import torch` then fails as it does without it.
    monkeypatch.setitem(sys.modules, "torch", None)
    assert isinstance(lfrl.load_model(models / "a.st"), lfrl.NumpyModel)
    with pytest.raises(ImportError, match="backend='torch' needs PyTorch"):
        lfrl.load_model(models / "a.st", backend="torch")


def test_save_model_round_trips_and_the_cli_takes_the_file(lfrl_bin, models, tmp_path):
    for name in ["a.st", "features.st"]:
        model = lfrl.load_model(models / name, backend="numpy")
        out = tmp_path / f"saved-{name}"
        sha = lfrl.save_model(model, out, arena=model.meta["arena"], env_steps=1234, seed=9, robot="py-robot",
                              reward_scale=0.01, states=model.states)
        again = lfrl.load_model(out, backend="numpy")
        assert again.meta["tensor_sha256"] == sha
        for (w, b), (w2, b2) in zip(model.layers + (model.extractor or []), again.layers + (again.extractor or [])):
            assert np.array_equal(w, w2) and np.array_equal(b, b2)
        assert np.array_equal(model.input_scale, again.input_scale)
        entries = again.meta["entries"]
        assert entries["kind"] == "private" and entries["robot"] == "py-robot" and entries["reward_scale"] == "0.01"
        assert again.meta["env_steps"] == 1234 and again.meta["seed"] == 9
        # The CLI: inspect, rollout (the same Q-values), eval.
        assert "kind          private" in run(lfrl_bin, "inspect", out)
        obs, q = rollout_q(lfrl_bin, out, steps=50)
        np.testing.assert_allclose(model(obs), q, rtol=1e-5, atol=1e-5)
        report = json.loads(run(lfrl_bin, "eval", out, "--env", "env2", "--episodes", 3, "--json"))
        assert report["episodes"] == 3 and 0.0 <= report["success_rate"] <= 1.0


def test_a_network_of_raw_observations_is_saved_with_unit_scaling(lfrl_bin, tmp_path):
    rng = np.random.default_rng(0)
    weights = {
        "0.weight": rng.normal(0, 0.1, (16, 28)).astype(np.float32),
        "0.bias": rng.normal(0, 0.1, 16).astype(np.float32),
        "2.weight": rng.normal(0, 0.1, (5, 16)).astype(np.float32),
        "2.bias": rng.normal(0, 0.1, 5).astype(np.float32),
    }
    out = tmp_path / "raw.st"
    lfrl.save_model(weights, out, arena="env2")
    model = lfrl.load_model(out, backend="numpy")
    assert np.array_equal(model.input_scale, np.ones(28, np.float32))
    obs, q = rollout_q(lfrl_bin, out, steps=30)
    hidden = np.maximum(obs @ weights["0.weight"].T + weights["0.bias"], 0)
    np.testing.assert_allclose(hidden @ weights["2.weight"].T + weights["2.bias"], q, rtol=1e-5, atol=1e-5)


def test_models_saved_from_python_fuse(lfrl_bin, models, tmp_path):
    paths = []
    for name in ["a.st", "b.st"]:
        model = lfrl.load_model(models / name, backend="numpy")
        paths.append(tmp_path / name)
        lfrl.save_model(model, paths[-1], arena=model.meta["arena"], reward_scale=0.01, states=model.states)
    run(lfrl_bin, "fuse", *paths, "--out", tmp_path / "fused.st", "--samples", 1000, "--epochs", 3, "--quiet")
    fused = lfrl.load_model(tmp_path / "fused.st", backend="numpy")
    assert fused.meta["entries"]["kind"] == "shared"


def test_a_truncated_or_foreign_file_raises_the_clis_message(models, tmp_path):
    data = (models / "a.st").read_bytes()
    truncated = tmp_path / "truncated.st"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"model file .*truncated\.st: .*\(truncated file, or extra bytes\)"):
        lfrl.load_model(truncated)
    foreign = tmp_path / "notes.st"
    foreign.write_text("hello, not a model\n" * 10)
    with pytest.raises(ValueError, match="not a binary safetensors model"):
        lfrl.load_model(foreign)
    with pytest.raises(OSError, match="cannot read model file"):
        lfrl.load_model(tmp_path / "missing.st")


def test_save_model_refuses_to_overwrite_and_bad_networks(models, tmp_path):
    model = lfrl.load_model(models / "a.st", backend="numpy")
    out = tmp_path / "keep.st"
    out.write_bytes(b"the user's file")
    with pytest.raises(FileExistsError, match="overwrite=True"):
        lfrl.save_model(model, out)
    assert out.read_bytes() == b"the user's file"
    lfrl.save_model(model, out, overwrite=True)
    assert lfrl.load_model(out, backend="numpy").meta["hidden"] == [32, 16]

    bad = lfrl.NumpyModel([(w.copy(), b.copy()) for w, b in model.layers], model.input_scale)
    bad.layers[1] = (bad.layers[1][0][:, :7], bad.layers[1][1])
    with pytest.raises(ValueError, match="layer 1 takes 7 inputs, the layer before gives 32"):
        lfrl.save_model(bad, tmp_path / "bad.st")
    nan = lfrl.NumpyModel([(w.copy(), b.copy()) for w, b in model.layers], model.input_scale)
    nan.layers[0][0][0, 0] = np.nan
    with pytest.raises(ValueError, match="model file"):
        lfrl.save_model(nan, tmp_path / "nan.st")
    with pytest.raises(ValueError, match="input_scale has 3 values"):
        lfrl.save_model({"0.weight": np.zeros((5, 28)), "0.bias": np.zeros(5)}, tmp_path / "s.st", input_scale=[1, 2, 3])
    with pytest.raises(ValueError, match="is not a layer"):
        lfrl.save_model({"conv.weight": np.zeros((5, 28))}, tmp_path / "s.st")
    with pytest.raises(TypeError, match="save_model takes"):
        lfrl.save_model("a.st", tmp_path / "s.st")
    assert not (tmp_path / "bad.st").exists() and not (tmp_path / "nan.st").exists() and not (tmp_path / "s.st").exists()


@pytest.mark.skipif(not HAS_TORCH, reason="torch is not installed")
def test_torch_models_equal_the_numpy_ones_and_round_trip(lfrl_bin, models, tmp_path):
    import torch

    from lfrl.torch_model import AppendFeatures, InputScale

    for name in ["a.st", "features.st", "shared.st"]:
        module = lfrl.load_model(models / name, backend="torch")
        assert isinstance(module, torch.nn.Sequential) and isinstance(module[0], InputScale)
        assert isinstance(module[1], AppendFeatures) == (name == "features.st")
        obs, q = rollout_q(lfrl_bin, models / name)
        with torch.no_grad():
            np.testing.assert_allclose(module(torch.from_numpy(obs)).numpy(), q, rtol=1e-5, atol=1e-5)
        out = tmp_path / name
        lfrl.save_model(module, out, arena="env2")
        obs, q = rollout_q(lfrl_bin, out, steps=50)
        with torch.no_grad():
            np.testing.assert_allclose(module(torch.from_numpy(obs)).numpy(), q, rtol=1e-5, atol=1e-5)
    # A plain MLP trained on raw observations, inside a module (as SB3's q_net holds one).
    holder = torch.nn.Module()
    holder.q_net = torch.nn.Sequential(torch.nn.Linear(28, 8), torch.nn.ReLU(), torch.nn.Linear(8, 5))
    lfrl.save_model(holder, tmp_path / "plain.st")
    assert np.array_equal(lfrl.load_model(tmp_path / "plain.st", backend="numpy").input_scale, np.ones(28, np.float32))
    with pytest.raises(ValueError, match="found Tanh"):
        lfrl.save_model(torch.nn.Sequential(torch.nn.Linear(28, 8), torch.nn.Tanh(), torch.nn.Linear(8, 5)), tmp_path / "t.st")
