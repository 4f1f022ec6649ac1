"""Model files from Python: ``load_model`` and ``save_model``, through the Rust code of the CLI.

A model file holds a Q-network (``layers.{2l}.weight`` [out, in] and ``.bias``, ReLU between
layers, PyTorch's ``nn.Sequential`` layout), the fixed input scaling of its observation spec
(``input_scale``: raw observation times scale before layer 0) and, for a ``--features`` model,
a frozen feature extractor whose Q-values are appended to the scaled observation (28 + 5
inputs). ``load_model`` gives the Q-function of raw observations, as ``lfrl rollout --model``
computes it.
"""

import json
import os
import re

import numpy as np

from lfrl import _lfrl


def _mlp(layers, x):
    """``x`` [batch, in] through Linear layers with ReLU between them, in float32."""
    for index, (weight, bias) in enumerate(layers):
        x = x @ weight.T + bias
        if index < len(layers) - 1:
            x = np.maximum(x, np.float32(0.0))
    return x


class NumpyModel:
    """A model file's Q-function in numpy: ``model(obs)`` takes raw observations, ``(28,)`` or
    ``(batch, 28)``, and returns their Q-values, ``(5,)`` or ``(batch, 5)`` float32.

    ``layers``: the Q-network's ``(weight [out, in], bias [out])`` float32 pairs;
    ``input_scale``: the 28 factors of the raw observation; ``extractor``: the frozen feature
    extractor's layers or None; ``meta``: the file's metadata (``arena``, ``env_steps``, ``seed``,
    ``hidden``, ``obs_spec``, ``action_spec``, ``entries`` with the lineage, ...); ``states`` and
    ``state_labels``: the kept observations and their labels, or None.
    """

    def __init__(self, layers, input_scale, extractor=None, meta=None, states=None, state_labels=None):
        self.layers = [(np.asarray(w, dtype=np.float32), np.asarray(b, dtype=np.float32)) for w, b in layers]
        self.input_scale = np.asarray(input_scale, dtype=np.float32)
        self.extractor = None
        if extractor is not None:
            self.extractor = [(np.asarray(w, dtype=np.float32), np.asarray(b, dtype=np.float32)) for w, b in extractor]
        self.meta = dict(meta or {})
        self.states = states
        self.state_labels = state_labels

    @property
    def n_inputs(self):
        return self.input_scale.shape[0]

    @property
    def n_actions(self):
        return self.layers[-1][0].shape[0]

    def __call__(self, obs):
        x = np.asarray(obs, dtype=np.float32)
        single = x.ndim == 1
        x = np.atleast_2d(x)
        if x.ndim != 2 or x.shape[1] != self.n_inputs:
            raise ValueError(f"observations must have shape ({self.n_inputs},) or (batch, {self.n_inputs}), got {np.shape(obs)}")
        x = x * self.input_scale
        if self.extractor is not None:
            x = np.concatenate([x, _mlp(self.extractor, x)], axis=1)
        q = _mlp(self.layers, x)
        return q[0] if single else q

    def __repr__(self):
        sizes = [self.layers[0][0].shape[1]] + [w.shape[0] for w, _ in self.layers]
        extractor = ", with a feature extractor" if self.extractor is not None else ""
        return f"NumpyModel({'-'.join(map(str, sizes))}{extractor}, arena {self.meta.get('arena')!r})"


def _torch_error():
    """Why torch cannot be used (it is missing, or its import fails), or None."""
    try:
        import torch  # noqa: F401
    except Exception as error:  # a CUDA wheel without its libraries raises ValueError or OSError
        return error
    return None


def load_model(path, backend=None):
    """The model file at ``path`` (any file the CLI writes: private, shared, ``--features``),
    read and checked by the same Rust code as ``lfrl inspect``; a damaged or foreign file raises
    ``ValueError`` with the CLI's message (``OSError`` when it cannot be read).

    ``backend="torch"``: a ``torch.nn.Sequential`` of raw observations: ``InputScale`` (the
    file's ``input_scale``) first, then for a ``--features`` model ``AppendFeatures`` (the frozen
    extractor), then ``Linear`` and ``ReLU`` layers with the file's weights; the file's metadata
    is its ``meta`` attribute. ``backend="numpy"``: a :class:`NumpyModel`. ``None`` (the
    default): torch when it can be imported, else numpy.
    """
    if backend not in (None, "torch", "numpy"):
        raise ValueError(f"backend must be 'torch', 'numpy' or None, got {backend!r}")
    raw = _lfrl.read_model(os.fspath(path))
    meta = {key: raw[key] for key in ("arena", "env_steps", "seed", "hidden", "format_version", "entries", "tensor_sha256")}
    meta["obs_spec"] = json.loads(raw["obs_spec"])
    meta["action_spec"] = json.loads(raw["action_spec"])
    model = NumpyModel(raw["layers"], raw["input_scale"], raw["extractor"], meta, raw["states"], raw["state_labels"])
    if backend == "numpy":
        return model
    error = _torch_error()
    if error is not None:
        if backend is None:
            return model
        raise ImportError(
            f"backend='torch' needs PyTorch, which cannot be imported ({error}); install torch, or use backend='numpy'"
        ) from error
    from lfrl.torch_model import to_torch

    return to_torch(model)


_KEY = re.compile(r"^(?:(extractor)\.)?(?:layers\.)?(\d+)\.(weight|bias)$")


def _as_array(value):
    if hasattr(value, "detach"):  # a torch tensor
        value = value.detach().cpu().numpy()
    return np.ascontiguousarray(value, dtype=np.float32)


def _from_weights(weights):
    """``(layers, extractor, input_scale)`` of a dict of arrays named as in a model file or a
    state_dict (``layers.0.weight`` or ``0.weight``, ``extractor.layers.0.weight``,
    ``input_scale``); ReLU is taken to sit between the layers."""
    networks = {None: {}, "extractor": {}}
    input_scale = None
    for key, value in weights.items():
        if key in ("input_scale", "0.scale", "scale"):
            input_scale = _as_array(value)
            continue
        match = _KEY.match(key)
        if match is None:
            raise ValueError(
                f"weights entry {key!r} is not a layer: expected names such as 'layers.0.weight', '0.bias', "
                "'extractor.layers.0.weight' or 'input_scale'"
            )
        network, index, kind = match.group(1), int(match.group(2)), match.group(3)
        networks[network].setdefault(index, {})[kind] = _as_array(value)

    def layers(entries, what):
        out = []
        for index in sorted(entries):
            if set(entries[index]) != {"weight", "bias"}:
                raise ValueError(f"{what} layer {index} needs both a weight and a bias")
            out.append((entries[index]["weight"], entries[index]["bias"]))
        return out

    if not networks[None]:
        raise ValueError("the weights hold no layers (names such as 'layers.0.weight')")
    extractor = layers(networks["extractor"], "extractor") if networks["extractor"] else None
    return layers(networks[None], "the Q-network"), extractor, input_scale


def save_model(
    model,
    path,
    *,
    arena="python",
    env_steps=0,
    seed=0,
    robot=None,
    init=None,
    features=None,
    reward_scale=None,
    gamma=None,
    episodes=None,
    input_scale=None,
    laser_range=3.5,
    states=None,
    overwrite=False,
):
    """Writes ``model`` as a private model file at ``path`` that the CLI takes (``lfrl
    inspect``, ``lfrl eval --model``, ``lfrl fuse``, ``lfrl upload``): through the Rust code of
    the CLI, checked as loading checks it, to a temporary file then renamed. An existing file is
    kept (``FileExistsError``) unless ``overwrite=True``. Returns the model's tensor SHA-256.

    ``model``: what :func:`load_model` returns (a ``torch.nn.Sequential`` or a
    :class:`NumpyModel`), any torch module of ``Linear`` and ``ReLU`` layers (an ``InputScale``
    or ``AppendFeatures`` of this package may open it; a module with a ``layers`` or ``q_net``
    attribute is taken by it), or a dict of weights (``layers.0.weight``/``0.weight`` arrays or
    tensors, ``input_scale``). The file computes what ``model`` computes on raw observations:
    ``input_scale`` is the model's own scaling layer; without one, the ``input_scale=`` given,
    or ones (a network trained on raw observations, as ``lfrl.make`` gives them).

    The file records a private model's lineage (``kind = private``, ``robot``, ``init``,
    ``features``), ``arena``, ``env_steps``, ``seed`` and the facts given (``reward_scale``,
    ``gamma``, ``episodes``), the simulator's observation spec for ``laser_range`` and its
    action spec; ``states`` (raw observations, ``(N, 28)``) are kept for ``lfrl fuse
    --sampling visited``. Pass the ``reward_scale`` the Q-values are in (the CLI trains at 0.01)
    when the model is to be fused with the CLI's.
    """
    if isinstance(model, NumpyModel):
        layers, extractor, own_scale = model.layers, model.extractor, model.input_scale
        if features is None and model.extractor is not None:
            features = model.meta.get("entries", {}).get("features")
    elif isinstance(model, dict):
        layers, extractor, own_scale = _from_weights(model)
    elif hasattr(model, "named_parameters"):
        from lfrl.torch_model import from_torch

        layers, extractor, own_scale = from_torch(model)
    else:
        raise TypeError(
            f"save_model takes a torch module, an lfrl NumpyModel or a dict of weights, got {type(model).__name__}"
        )
    if own_scale is not None and input_scale is not None:
        raise ValueError("the model has its own input scaling: do not pass input_scale= as well")
    scale = own_scale if own_scale is not None else input_scale
    if scale is None:
        scale = np.ones(layers[0][0].shape[1] - (0 if extractor is None else extractor[-1][0].shape[0]), np.float32)
    if extractor is not None and features is None:
        features = "python"
    record = {
        "arena": str(arena),
        "env_steps": int(env_steps),
        "seed": int(seed),
        "robot": robot,
        "init": init,
        "features": features,
        "reward_scale": None if reward_scale is None else float(reward_scale),
        "gamma": None if gamma is None else float(gamma),
        "episodes": None if episodes is None else int(episodes),
    }
    layers = [(_as_array(w), _as_array(b)) for w, b in layers]
    if extractor is not None:
        extractor = [(_as_array(w), _as_array(b)) for w, b in extractor]
    if states is not None:
        states = np.ascontiguousarray(states, dtype=np.float32)
        if states.ndim != 2:
            raise ValueError(f"states must be (N, 28) raw observations, got shape {states.shape}")
    return _lfrl.write_model(
        os.fspath(path),
        layers,
        _as_array(scale),
        record,
        extractor=extractor,
        states=states,
        laser_range=float(laser_range),
        overwrite=bool(overwrite),
    )
