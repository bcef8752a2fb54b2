"""The torch modules of the networks: training only (serving is :mod:`~.forward`, numpy).

:func:`build_network` turns the layer sequence of :func:`estimator.forward.layers`
into a ``torch.nn.Sequential``, so torch and numpy share one description of every architecture;
:func:`weights_of` and :func:`load_weights` move the parameters between the two.
"""

import numpy as np

from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.estimator.forward import Normalisation, default_arch, layers


def _torch():
    import torch
    return torch


def build_network(arch):
    """A ``torch.nn.Sequential`` for ``arch``; input ``[shape=(B,) + feature_shape]``."""
    torch = _torch()
    nn = torch.nn

    class Permute(nn.Module):
        """(B, T, C) -> (B, C, T): time-major features to Conv1d layout."""

        def forward(self, x):
            return x.transpose(1, 2)

    class Unsqueeze(nn.Module):
        """(B, L) -> (B, 1, L): a raw signal as one Conv1d channel."""

        def forward(self, x):
            return x.unsqueeze(1)

    modules = []
    for layer in layers(arch):
        kind = layer[0]
        if kind == 'permute':
            modules.append(Permute())
        elif kind == 'unsqueeze':
            modules.append(Unsqueeze())
        elif kind == 'conv':
            _, c_in, c_out, k, stride = layer
            modules.append(nn.Conv1d(c_in, c_out, k, stride))
        elif kind == 'relu':
            modules.append(nn.ReLU())
        elif kind == 'pool':
            modules.append(nn.AvgPool1d(layer[1], layer[1]))
        elif kind == 'flatten':
            modules.append(nn.Flatten())
        elif kind == 'linear':
            modules.append(nn.Linear(layer[1], layer[2]))
        else:       # layers() only makes the kinds above
            raise ConfigError(f'layer {kind!r} has no torch module')
    return nn.Sequential(*modules)


def weights_of(network):
    """The parameters of a torch network as ``{name: float32 array}`` (copies)."""
    return {k: v.detach().cpu().numpy().astype(np.float32, copy=True)
            for k, v in network.state_dict().items()}


def load_weights(network, weights):
    """Copy ``{name: array}`` into a :func:`build_network` module (strict); returns it."""
    torch = _torch()
    network.load_state_dict({k: torch.from_numpy(np.ascontiguousarray(v, np.float32))
                             for k, v in weights.items()}, strict=True)
    return network


def network_of(estimator):
    """A torch module holding ``estimator``'s weights (e.g. to compare with torch)."""
    return load_weights(build_network(estimator.arch), estimator.weights).eval()


def count_parameters(network):
    """Number of trainable parameters of a torch module."""
    return sum(p.numel() for p in network.parameters() if p.requires_grad)


def build_estimator(kind, feature_config=None, arch=None, normalisation=None, meta=None,
                    seed=0):
    """A fresh (untrained) estimator of ``kind``; networks are initialised from ``seed``
    (torch's default initialisation, as training starts)."""
    from grinding_force_estimator.estimator.runtime import Estimator, feature_config_for
    torch = _torch()
    feature_config = feature_config or feature_config_for(kind)
    meta = dict(meta or {})
    if kind == 'lpf':
        return Estimator(kind, feature_config, meta=meta)
    arch = arch or default_arch(kind, feature_config.shape)
    torch.manual_seed(seed)
    network = build_network(arch)
    if normalisation is None:
        width = feature_config.shape[-1] if len(feature_config.shape) > 1 else 1
        normalisation = Normalisation([0.0] * width, [1.0] * width)
    return Estimator(kind, feature_config, weights_of(network), normalisation, meta=meta,
                     arch=arch)
