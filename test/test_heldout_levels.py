"""A small CNN+MS learns the frequency-force law from the continuous protocol and is right at a
held-out force level; trained on the paper's five levels it is not (issue 13).

Both models see the same simulator (per-trial randomisation on, Data1's sensor model) and
the same number of training windows; the held-out level 3.0 N is at least 0.5 N from every
training level of either protocol (the paper's levels 2.0 and 3.5 N; the continuous levels
exclude 2.5-3.5 N).
"""

import numpy as np
import pytest

from grinding_force_estimator.training.dataset import load_trials
from grinding_force_estimator.training.windows import window_set
from grinding_force_estimator.evaluation import evaluate as E
from grinding_force_estimator.training import trainer as T
from grinding_force_estimator.sim import datasets

HELD_OUT_N = 3.0
RECIPE = {'shift_bands': 3.0}
EPOCHS = 150
BIAS_LIMIT_N = 0.15


def _trials(tmp_path, name, **kw):
    out = datasets.simulate_dataset('continuous', tmp_path / name, progress=None, **kw)
    levels = np.ravel(datasets.continuous_levels(datasets.resolve_settings('continuous', **kw)))
    assert np.min(np.abs(levels - HELD_OUT_N)) >= 0.5      # never trained near the level
    return load_trials(out, split='train')


@pytest.fixture(scope='module')
def data(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('heldout')
    common = dict(test_per_level=0, seed=3)
    new = _trials(tmp, 'continuous', train_trials=10, levels_per_contact=3, hold_s=1.6,
                     force_bands_n=((0.5, 2.5), (3.5, 6.5)), **common)
    old = _trials(tmp, 'five_levels', train_trials=10, levels_per_contact=1, hold_s=4.8,
                     force_bands_n=[(v, v) for v in (0.5, 2.0, 3.5, 5.0, 6.5)], **common)
    test = load_trials(datasets.simulate_dataset(
        'continuous', tmp / 'test', progress=None, train_trials=0, test_levels_n=(HELD_OUT_N,),
        test_per_level=3, test_duration_s=4.0, seed=4), split='test')
    return new, old, test


def _bias_at_heldout(trials, test, **options):
    config = T.model_feature_config('cnn_ms')
    ws = window_set(trials, config, 32)
    est, _ = T.train_arrays('cnn_ms', config, ws.x, ws.y,
                            config=T.PAPER.replace(epochs=EPOCHS, seed=0, **options),
                            progress=lambda m: None)
    result = E.evaluate_trials({'cnn_ms': est}, test, stride=16)
    row = E.per_level(result, test)['cnn_ms'][HELD_OUT_N]
    return row, len(ws)


@pytest.mark.slow
def test_continuous_protocol_reads_the_law_at_a_heldout_level_five_levels_do_not(data):
    new, old, test = data
    good, n_new = _bias_at_heldout(new, test, **RECIPE)
    bad, n_old = _bias_at_heldout(old, test)
    print(f'held-out {HELD_OUT_N} N: continuous + shift: RMSE {good["rmse"]:.3f} bias '
          f'{good["bias"]:+.3f} ({n_new} windows); five levels: RMSE {bad["rmse"]:.3f} bias '
          f'{bad["bias"]:+.3f} ({n_old} windows)')
    # measured: continuous + shift +0.04 N (RMSE 0.41: a small, short-trained model and the
    # per-trial friction spread); five levels +0.48 N, pulled towards the trained 3.5 N level
    assert abs(good['bias']) <= BIAS_LIMIT_N and good['rmse'] <= 0.5
    # the same check fails for the paper's protocol
    assert abs(bad['bias']) > BIAS_LIMIT_N
