"""The held-out-levels experiment: its design, the pooling over seeds, the tables, a quick run."""

import json
import math

import numpy as np
import pytest

from grinding_force_estimator.experiments import heldout as H
from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.sim import datasets


def test_design_keeps_every_heldout_level_away_from_training():
    H.check_design()
    for lv in H.HELDOUT_LEVELS_N:
        for lo, hi in H.TRAIN_BANDS_N:
            assert lv < lo - 0.49 or lv > hi + 0.49
    assert min(H.HELDOUT_LEVELS_N) < H.TRAIN_BANDS_N[0][0]      # beyond, below
    assert max(H.HELDOUT_LEVELS_N) > H.TRAIN_BANDS_N[-1][1]     # beyond, above
    with pytest.raises(ConfigError, match=r'held-out level 2 N is 0.30 N from the training '
                                          r'band \(2.3, 2.8\)'):
        H.check_design((2.0,), ((2.3, 2.8),))


def test_protocol_settings():
    s = H.FULL
    lev = datasets.resolve_settings('continuous', **H.dataset_settings('levels', 0, s))
    con = datasets.resolve_settings('continuous', **H.dataset_settings('continuous', 0, s))
    # the same trials, the same contact time per trial
    assert lev['train_trials'] == con['train_trials'] == s['train_trials']
    assert lev['hold_s'] * lev['levels_per_contact'] == con['hold_s'] * con['levels_per_contact']
    assert sorted({v for t in datasets.continuous_levels(lev) for c in t for v in c}) \
        == list(H.IN_RANGE_LEVELS_N)
    lv = np.ravel(datasets.continuous_levels(con))
    assert all(any(lo <= v <= hi for lo, hi in H.TRAIN_BANDS_N) for v in lv)
    assert np.unique(lv).size > 0.9 * lv.size          # continuous, not a few levels
    t = H.test_settings(0, s, offset_n=2.0)
    assert t['train_trials'] == 0 and t['offset_n'] == 2.0
    assert set(t['test_levels_n']) == set(H.HELDOUT_LEVELS_N + H.IN_RANGE_LEVELS_N)
    with pytest.raises(ConfigError, match="protocol='paper'"):
        H.dataset_settings('paper', 0, s)


def _row(lv, rmse, bias, trials, sd, n=100):
    return {'level_n': lv, 'rmse': rmse, 'bias': bias, 'trials': trials, 'n': n,
            'trial_bias_sd': sd, 'reference_mean': lv - 0.1, 'estimate_mean': lv - 0.1 + bias}


def test_pool_levels_over_seeds_and_targets():
    a = {'cnn_ms': {lv: _row(lv, 0.2, 0.1, 2, 0.1) for lv in H.HELDOUT_LEVELS_N
                    + H.IN_RANGE_LEVELS_N}}
    b = {'cnn_ms': {lv: _row(lv, 0.4, -0.1, 2, 0.1, n=300) for lv in H.HELDOUT_LEVELS_N
                    + H.IN_RANGE_LEVELS_N}}
    pooled = H.pool_levels([a, b])['cnn_ms'][2.0]
    assert pooled['trials'] == 4 and pooled['n'] == 400
    assert pooled['rmse'] == pytest.approx(math.sqrt((100 * 0.04 + 300 * 0.16) / 400))
    assert pooled['bias'] == pytest.approx((100 * 0.1 - 300 * 0.1) / 400)
    # trial means: within-seed spread 0.1 around +0.1 and -0.1 (two trials each)
    assert pooled['trial_bias_sd'] == pytest.approx(math.sqrt((0.01 + 0.01 + 4 * 0.01) / 3))
    t = H.targets(H.pool_levels([a, b]))
    assert t['ratio'] == pytest.approx(1.0) and t['rmse_ok'] is False
    assert t['max_abs_bias_n'] == pytest.approx(0.05) and t['bias_ok'] is True
    assert t['bias_standard_error_n'][2.0] == pytest.approx(pooled['trial_bias_sd'] / 2)


@pytest.mark.slow
def test_quick_run_reports_every_model_and_level(tmp_path):
    rep = H.run(tmp_path / 'h', quick=True, progress=lambda m: None, train_trials=2,
                models=['lpf', 'cnn_ms', 'fused'], epochs=5)
    assert set(rep['pooled']) == set(H.PROTOCOLS)
    for p in H.PROTOCOLS:
        for case in ('test', 'test_offset'):
            rows = rep['pooled'][p][case]
            assert set(rows) == {'lpf', 'cnn_ms', 'fused'}
            assert sorted(rows['cnn_ms']) == sorted(H.HELDOUT_LEVELS_N + H.IN_RANGE_LEVELS_N)
        # the offset shows on the low-pass, 2 N at every level
        off = rep['pooled'][p]['test_offset']['lpf']
        assert all(abs(r['bias'] - 2.0) < 0.3 for r in off.values())
        assert rep['targets'][p]['heldout_rmse_n'] > 0
    md = (tmp_path / 'h' / 'heldout.md').read_text()
    assert '| 3.5* |' in md and '| 2.75 |' in md and 'CNN+MS against the targets' in md
    assert md == H.tables_markdown(json.loads((tmp_path / 'h' / 'heldout.json').read_text(),
                                              object_hook=_float_keys))
    # and as the reproduction's tables.md renders it, from the report read back as it is
    assert md == H.tables_markdown(json.loads((tmp_path / 'h' / 'heldout.json').read_text()))
    assert (tmp_path / 'h' / 'fig_heldout_calibration.png').stat().st_size > 10_000
    # a second run reuses the datasets and the model files
    again = H.run(tmp_path / 'h', quick=True, progress=lambda m: None, train_trials=2,
                  models=['lpf', 'cnn_ms', 'fused'], epochs=5)
    assert again['pooled'] == json.loads(json.dumps(rep['pooled']), object_hook=_float_keys)


def _float_keys(d):
    out = {}
    for k, v in d.items():
        try:
            out[float(k)] = v
        except ValueError:
            out[k] = v
    return out
