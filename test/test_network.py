"""The torch modules (training only): the paper's TDNN table, the baselines' sizes, weights
between torch and numpy."""

import numpy as np
import pytest
import torch

from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.estimator.forward import count_parameters, default_arch, layers
from grinding_force_estimator.training.network import (build_estimator, build_network,
                                                       load_weights, network_of, weights_of)


def test_tdnn_matches_the_paper_table():
    arch = default_arch('cnn_ms', (17, 45))
    net = build_network(arch)
    assert sum(p.numel() for p in net.parameters()) == count_parameters(arch) == 5021
    shapes = []
    x = torch.zeros(1, 17, 45)
    for layer in net:
        x = layer(x)
        shapes.append(tuple(x.shape[1:]))
    # permute, conv, relu, pool, conv, relu, pool, flatten, fc, relu, fc, relu, fc
    assert shapes == [(45, 17), (20, 15), (20, 15), (20, 7), (10, 6), (10, 6), (10, 3), (30,),
                      (30,), (30,), (30,), (30,), (1,)]
    assert [layer[0] for layer in layers(arch)].count('relu') == 4


def test_baseline_sizes():
    fnn_ms = build_network(default_arch('fnn_ms', (17, 45)))
    assert fnn_ms[1].in_features == 765
    fnn = build_network(default_arch('fnn', (256,)))
    assert [m.out_features for m in fnn if isinstance(m, torch.nn.Linear)] == [50, 50, 1]
    assert fnn[1].in_features == 256
    with pytest.raises(ConfigError, match="model kind 'lpf' has no network"):
        default_arch('lpf', (1,))
    with pytest.raises(ConfigError, match="unknown architecture type 'rnn'"):
        build_network({'type': 'rnn', 'hidden': []})
    with pytest.raises(ConfigError, match='leaves no time steps'):
        build_network({'type': 'tdnn', 'steps': 3, 'n_in': 4, 'conv': [[2, 3, 1], [2, 3, 1]],
                       'pool': 2, 'hidden': []})


def test_weights_move_between_torch_and_numpy_unchanged():
    est = build_estimator('cnn_ms', seed=4)
    net = network_of(est)
    back = weights_of(net)
    assert back.keys() == est.weights.keys()
    for k in back:
        np.testing.assert_array_equal(back[k], est.weights[k])
    other = load_weights(build_network(est.arch), back)
    for a, b in zip(other.parameters(), net.parameters()):
        assert torch.equal(a, b)
    # the same seed gives the same initial network, another seed another one
    assert np.array_equal(build_estimator('cnn_ms', seed=4).weights['1.weight'],
                          est.weights['1.weight'])
    assert not np.array_equal(build_estimator('cnn_ms', seed=5).weights['1.weight'],
                              est.weights['1.weight'])
