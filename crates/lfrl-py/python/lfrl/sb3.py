"""stable-baselines3 and model files: ``load_dqn`` makes a model file an SB3 ``DQN`` (to train
further, or to act), ``save_dqn`` writes an SB3 DQN as a private model file the CLI takes
(``lfrl eval``, ``lfrl fuse``, ``lfrl upload``). Needs ``torch`` and ``stable-baselines3``.

SB3's ``MlpPolicy`` feeds the raw observations of ``lfrl.make`` to its network (a Box space is
not scaled), so ``load_dqn`` folds the file's ``input_scale`` into the first layer's weights
(``W x (s * obs) = (W diag(s)) obs``) and ``save_dqn`` writes the network with unit scaling: the
file computes what the SB3 network computes on raw observations.
"""

import numpy as np

from lfrl.models import load_model, save_model


def _linears(dqn):
    import torch

    return [m for m in dqn.q_net.q_net if isinstance(m, torch.nn.Linear)]


def load_dqn(path, env, **dqn_kwargs):
    """An SB3 ``DQN("MlpPolicy", env, ...)`` whose ``q_net`` (and ``q_net_target``) hold the
    weights of the model file at ``path``, its input scaling folded into the first layer, so it
    acts as ``lfrl eval`` does: ``dqn.predict(obs, deterministic=True)`` is the file's greedy
    action. ``policy_kwargs["net_arch"]`` is the file's hidden sizes (another is refused);
    other keywords go to ``DQN`` (``learning_rate``, ``exploration_initial_eps``, ``seed``, ..).
    A ``--features`` model (a frozen extractor inside) has no SB3 equivalent and is refused.
    """
    import torch
    from stable_baselines3 import DQN

    model = load_model(path, backend="numpy")
    if model.extractor is not None:
        raise ValueError(f"{path}: a --features model (with a frozen feature extractor) has no SB3 DQN equivalent")
    hidden = [int(np.asarray(w).shape[0]) for w, _ in model.layers[:-1]]
    policy_kwargs = dict(dqn_kwargs.pop("policy_kwargs", None) or {})
    if "net_arch" in policy_kwargs and list(policy_kwargs["net_arch"]) != hidden:
        raise ValueError(f"{path}: its hidden sizes are {hidden}, not policy_kwargs['net_arch'] {policy_kwargs['net_arch']}")
    policy_kwargs["net_arch"] = hidden
    dqn = DQN("MlpPolicy", env, policy_kwargs=policy_kwargs, **dqn_kwargs)
    linears = _linears(dqn)
    n_inputs, n_actions = int(np.asarray(model.layers[0][0]).shape[1]), int(np.asarray(model.layers[-1][0]).shape[0])
    if linears[0].in_features != n_inputs or linears[-1].out_features != n_actions:
        raise ValueError(
            f"{path}: the model takes {n_inputs} inputs and gives {n_actions} actions; the environment's network "
            f"takes {linears[0].in_features} and gives {linears[-1].out_features}"
        )
    scale = np.asarray(model.input_scale, dtype=np.float32)
    with torch.no_grad():
        for index, (linear, (weight, bias)) in enumerate(zip(linears, model.layers)):
            weight = np.asarray(weight, dtype=np.float32)
            if index == 0:
                weight = weight * scale[None, :]
            linear.weight.copy_(torch.from_numpy(np.ascontiguousarray(weight)))
            linear.bias.copy_(torch.from_numpy(np.asarray(bias, dtype=np.float32)))
    dqn.q_net_target.load_state_dict(dqn.q_net.state_dict())
    return dqn


def save_dqn(dqn, path, **kwargs):
    """Writes the Q-network of the SB3 DQN ``dqn`` as a private model file at ``path``
    (``lfrl.save_model`` with unit input scaling: the network of raw observations); keywords
    go to ``save_model`` (``arena``, ``env_steps``, ``seed``, ``robot``, ``reward_scale``,
    ``overwrite``, ..). ``env_steps`` defaults to the steps ``dqn`` has trained. Returns the
    model's tensor SHA-256."""
    kwargs.setdefault("env_steps", int(getattr(dqn, "num_timesteps", 0)))
    return save_model(dqn.q_net, path, **kwargs)
