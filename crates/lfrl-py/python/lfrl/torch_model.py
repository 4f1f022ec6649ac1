"""The torch side of ``load_model`` and ``save_model`` (imported only when torch is used)."""

import numpy as np
import torch
from torch import nn


class InputScale(nn.Module):
    """Multiplies raw observations by a model file's ``input_scale`` (a buffer, not trained)."""

    def __init__(self, scale):
        super().__init__()
        self.register_buffer("scale", torch.as_tensor(np.asarray(scale, dtype=np.float32)))

    def forward(self, x):
        return x * self.scale


class AppendFeatures(nn.Module):
    """``[x, extractor(x)]``: the frozen feature extractor of a ``--features`` model (its
    parameters do not require gradients)."""

    def __init__(self, extractor):
        super().__init__()
        self.extractor = extractor
        for parameter in self.extractor.parameters():
            parameter.requires_grad_(False)

    def forward(self, x):
        return torch.cat([x, self.extractor(x)], dim=-1)


def _sequential(layers):
    modules = []
    for index, (weight, bias) in enumerate(layers):
        linear = nn.Linear(weight.shape[1], weight.shape[0])
        with torch.no_grad():
            linear.weight.copy_(torch.from_numpy(np.array(weight, dtype=np.float32)))
            linear.bias.copy_(torch.from_numpy(np.array(bias, dtype=np.float32)))
        modules.append(linear)
        if index < len(layers) - 1:
            modules.append(nn.ReLU())
    return modules


def to_torch(model):
    """A :class:`lfrl.models.NumpyModel` as an ``nn.Sequential`` of raw observations."""
    modules = [InputScale(model.input_scale)]
    if model.extractor is not None:
        modules.append(AppendFeatures(nn.Sequential(*_sequential(model.extractor))))
    sequential = nn.Sequential(*modules, *_sequential(model.layers))
    sequential.meta = model.meta
    return sequential


def _linear_layers(modules, what):
    """The ``(weight, bias)`` pairs of Linear modules with a ReLU between each two."""
    layers = []
    expect_linear = True
    for module in modules:
        if isinstance(module, nn.Linear) and expect_linear:
            if module.bias is None:
                raise ValueError(f"{what}: a Linear layer without a bias cannot be saved (model files have biases)")
            layers.append((module.weight.detach().cpu().numpy(), module.bias.detach().cpu().numpy()))
            expect_linear = False
        elif isinstance(module, nn.ReLU) and not expect_linear:
            expect_linear = True
        elif isinstance(module, (nn.Flatten, nn.Identity)):
            continue
        else:
            raise ValueError(
                f"{what}: save_model takes Linear layers with a ReLU between each two, found {type(module).__name__} "
                f"where a {'Linear' if expect_linear else 'ReLU'} layer belongs"
            )
    if not layers or expect_linear:
        raise ValueError(f"{what}: the network must end with a Linear layer")
    return layers


def from_torch(module):
    """``(layers, extractor, input_scale)`` of a torch module (see ``lfrl.save_model``)."""
    for attribute in ("layers", "q_net"):
        inner = getattr(module, attribute, None)
        if isinstance(inner, nn.Module) and not isinstance(module, nn.Sequential):
            return from_torch(inner)
    modules = list(module.children()) if isinstance(module, nn.Sequential) else [module]
    input_scale, extractor = None, None
    if modules and isinstance(modules[0], InputScale):
        input_scale = modules.pop(0).scale.detach().cpu().numpy()
    if modules and isinstance(modules[0], AppendFeatures):
        inner = modules.pop(0).extractor
        extractor = _linear_layers(list(inner.children()) if isinstance(inner, nn.Sequential) else [inner], "the extractor")
    return _linear_layers(modules, "the Q-network"), extractor, input_scale
