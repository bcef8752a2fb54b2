"""Fixtures the training and evaluation tests of the fused model kind share: a tiny synthetic
dataset (``training.write_synthetic_dataset``) and a fused model trained on it with
``gfe train --model fused`` (2 epochs: seconds). Import both names into a test module."""

import pytest

from grinding_force_estimator import training as T
from grinding_force_estimator.cli import main


@pytest.fixture(scope='module')
def dataset(tmp_path_factory):
    return T.write_synthetic_dataset(tmp_path_factory.mktemp('synthetic') / 'data', n_train=4,
                                     n_test=2, seconds=3.0)


@pytest.fixture(scope='module')
def fused_file(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp('fused') / 'fused.pt'
    assert main(['train', '--data', str(dataset), '--model', 'fused', '--epochs', '2',
                 '--out', str(out)]) == 0
    return out
