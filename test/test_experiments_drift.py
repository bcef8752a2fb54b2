"""The drift-immunity matrix (experiments.drift): sensor conditions, targets, tables."""

import numpy as np
import pytest

from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.experiments import drift as D


def _trial(n=4000):
    stamps = np.arange(n, dtype=np.int64) * 1_000_000
    z = np.where(np.arange(n) > 2000, 3.0, 0.0)
    return {'stamps_ns': stamps, 'wrist': z, 'reference': z, 'scored': z > 0, 'tare_k': 1500,
            'mu': 0.5}


def test_conditions_add_their_sensor_error_to_the_same_trial():
    t = _trial()
    clean = D.measured(t, 'clean', 3)
    offset = D.measured(t, 'offset_+2', 3)
    assert np.allclose(offset - clean, 2.0)            # same seed: same noise, +2 N
    mass = D.measured(t, 'tare_mass_1.5', 3)
    late = slice(1500, 2000)                           # in the air, the mass taken off
    assert np.mean(mass[late]) - np.mean(clean[late]) == pytest.approx(1.5, abs=0.03)
    pushed = D.measured(t, 'hysteresis_100N', 3)
    assert abs(np.mean(pushed[late])) > 2.0            # the residual of 100 N pushes


def _cell(rmse, bias=0.0, ratio=1.0):
    return {'rmse': rmse, 'bias': bias, 'ratio': ratio, 'rmse_ci': [rmse * 0.9, rmse * 1.1],
            'bias_ci': [bias - 0.01, bias + 0.01], 'trials': 3}


def test_targets_and_the_table_name_what_is_met():
    m = {'clean': {n: _cell(0.1) for n in D.ESTIMATORS},
         'offset_+2': {'lpf': _cell(2.0, 2.0, 20.0), 'cnn_ms': _cell(0.4),
                       'fused_legacy': _cell(0.3), 'fused': _cell(0.16, 0.06, 1.6)},
         'long/clean': {n: _cell(0.2) for n in D.ESTIMATORS}}
    t = D.targets(m)
    assert t['air_rmse_max_n'] == {'value': 0.16, 'target': 0.15, 'met': False}
    assert not t['air_abs_bias_max_n']['met'] and not t['air_ratio_max']['met']
    assert t['clean_vs_lowpass_max']['met'] and t['vs_cnn_ms_max']['met']
    assert t['long_contact_floor_n']['value'] == {'long/clean': 0.2}
    md = D.tables_markdown({'settings': dict(D.QUICK, seed=5, quick=True), 'matrix': m,
                            'targets': t})
    assert '| offset_+2 | 2.000 / +2.000 (20.00x) [1.800, 2.200]' in md
    assert '| air_rmse_max_n | 0.160 | 0.15 | no |' in md


def test_settings_keep_an_air_phase_every_30_s_and_a_long_contact():
    with pytest.raises(ConfigError, match='contact_s=40.0: an air phase at least every 30 s'):
        D.check_settings(dict(D.QUICK, contact_s=40.0))
    with pytest.raises(ConfigError, match='long_s=30.0'):
        D.check_settings(dict(D.QUICK, long_s=30.0))


def test_trials_are_fresh_per_seed_and_within_the_level_range():
    a = D.trial_specs(D.TEST_SEED, 'air', 'default', D.QUICK)
    b = D.trial_specs(D.DEV_SEED, 'air', 'default', D.QUICK)
    assert {s.seed for s in a}.isdisjoint({s.seed for s in b})
    levels = [k[1] for s in a for prof in s.contacts for k in prof]
    assert min(levels) >= 0.5 and max(levels) <= 6.5
    assert [s.force_command_n for s in a] == [1.5, 3.5, 5.5]
    long = D.trial_specs(D.TEST_SEED, 'long', 'default', D.QUICK)
    assert len(long) == 1 and long[0].contacts[0][-1][0] >= 60.0
