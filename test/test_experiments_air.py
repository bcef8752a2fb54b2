"""The in-air recordings (experiments/air.py): in the air only, labelled 0 N, the spindle
running and the tool moving, reused when the settings match."""

import pytest

from grinding_force_estimator.training.dataset import (air_end_indices, contact_end_indices,
                                                       load_trials)
from grinding_force_estimator.experiments.air import air_dataset


@pytest.mark.slow
def test_air_dataset_is_in_air_only_labelled_zero_and_reused(tmp_path):
    out = air_dataset(tmp_path / 'air', trials=1, duration_s=3.0, seed=5,
                      progress=lambda m: None)
    manifest = (out / 'manifest.json').stat().st_mtime_ns
    (trial,) = load_trials(out, split='train')
    assert contact_end_indices(trial, 512, 1).size == 0      # never in contact
    air = air_end_indices(trial, 512, 1)
    assert air.size == trial.wrist.size - 511                 # every window is an air window
    assert abs(trial.reference).max() < 0.01                  # label: the reference, 0 N
    assert trial.wrist[1500:].std() > 0.01                    # the spindle runs, the tool moves
    assert air_dataset(out, trials=1, duration_s=3.0, seed=5) == out
    assert (out / 'manifest.json').stat().st_mtime_ns == manifest   # same settings: reused
    # other settings: simulated anew
    air_dataset(out, trials=1, duration_s=2.0, seed=5, progress=lambda m: None)
    (trial,) = load_trials(out, split='train')
    assert trial.wrist.size == 2000
