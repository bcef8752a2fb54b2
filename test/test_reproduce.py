"""``gfe reproduce --quick``: the whole pipeline end to end (simulate, train, evaluate, report,
tables, figures), its report schema, and the one result of the quick run that is robust: the
MS models are not fooled by the 2 N offsets of cases b) and c), the raw-force models are."""

import json
import math

import pytest

from grinding_force_estimator import reproduce as R

CASES = ('a', 'b', 'c', 'd')
MODELS = ('lpf', 'fnn', 'cnn', 'fnn_ms', 'cnn_ms', 'fused')
LAG_MODELS = MODELS
METHODS = ('cnn', 'cnn_stft', 'cnn_mfcc', 'cnn_ms_all', 'cnn_ms_lc')


@pytest.fixture(scope='module')
def quick(tmp_path_factory):
    from grinding_force_estimator.cli import main
    out = tmp_path_factory.mktemp('reproduce') / 'quick'
    assert main(['reproduce', '--out', str(out), '--quick', '--jobs', '2']) == 0
    return out, json.loads((out / 'report.json').read_text())


def _finite(x):
    return isinstance(x, (int, float)) and math.isfinite(x)


@pytest.mark.slow
def test_quick_report_schema_and_files(quick):
    out, r = quick
    assert r['mode'] == 'quick' and r['schema_version'] == 1
    for key in ('rmse', 'mae', 'max_error'):
        assert set(r[key]) == set(CASES)
        for case in CASES:
            assert set(r[key][case]) == set(MODELS)
            assert all(_finite(v) and v >= 0 for v in r[key][case].values()), (key, case)
    for case in CASES:
        for m in MODELS:   # MAE <= RMSE <= max error, per definition
            assert r['mae'][case][m] <= r['rmse'][case][m] + 1e-9 <= r['max_error'][case][m] + 2e-9
    assert set(r['low_band_deletion']) == {'a', 'c'}
    for case in ('a', 'c'):
        assert set(r['low_band_deletion'][case]) == {str(k) for k in range(6)}
        assert all(_finite(v) for v in r['low_band_deletion'][case].values())
        # k = 5 is the CNN+MS model itself, k = 0 CNN+MS(all)
        assert r['low_band_deletion'][case]['5'] == r['rmse'][case]['cnn_ms']
        assert r['low_band_deletion'][case]['0'] == r['frequency_methods'][case]['cnn_ms_all']
    for case in CASES:
        assert set(r['frequency_methods'][case]) == set(METHODS)
        assert all(_finite(v) for v in r['frequency_methods'][case].values())
        assert r['frequency_methods'][case]['cnn'] == r['rmse'][case]['cnn']
        # every model was scored on the same test trials
        trials = {m: set(r['per_trial_rmse'][case][m]) for m in MODELS}
        assert len({frozenset(v) for v in trials.values()}) == 1 and trials['lpf']
    assert r['paper']['rmse']['b']['cnn_ms'] == 0.272
    assert r['settings']['epochs'] == R.QUICK['epochs'] and r['seeds']['training'] == 0
    assert _finite(r['run_time_s']) and r['run_time_s'] > 0
    assert r['hysteresis']['trials'] >= 1 and _finite(r['hysteresis']['residual_mean_n'])
    assert set(r['patterns']) and all(isinstance(p['holds'], bool)
                                      for p in r['patterns'].values())
    for name in ('features', 'estimates', 'frequency_methods', 'low_band_deletion',
                 'hysteresis'):
        png = out / r['figures'][name]
        assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and png.stat().st_size > 20_000
    tables = (out / 'tables.md').read_text()
    assert '| b) Data2' in tables and '(0.272)' in tables
    # issue 8: fused column, lag table and figure, tared-sensor labels
    assert '| fused |' in tables and '## Lag' in tables and 'tared-sensor labels' in tables
    lag = r['lag']
    assert lag['trials'] >= 2 and lag['period_s'] == 2.0
    for m in LAG_MODELS:
        assert lag[m]['steps'] >= 2, (m, lag[m])
        assert _finite(lag[m]['delay_90_s']) and _finite(lag[m]['overshoot']), (m, lag[m])
    assert abs(lag['lpf']['delay_90_s']) < 0.2, lag['lpf']   # 5 Hz low-pass: tens of ms
    png = out / r['figures']['lag']
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and png.stat().st_size > 20_000
    for case in CASES:
        ts = r['tared_sensor_labels'][case]
        assert ts['cnn_ms_reference'] == r['rmse'][case]['cnn_ms']
        assert _finite(ts['cnn_ms_tared_sensor']) and ts['cnn_ms_tared_sensor'] > 0
        assert ts['ratio'] == pytest.approx(ts['cnn_ms_tared_sensor'] / ts['cnn_ms_reference'],
                                            rel=1e-2)
    assert r['training']['fused']['air_level_n'] is not None
    assert r['training']['fused']['kind'] == 'fused'
    # the fused estimator wraps the CNN+MS trained with in-air windows, reported beside cnn_ms
    assert r['training'][R.AIR_MODEL]['train_windows'] > r['training']['cnn_ms']['train_windows']
    for case in CASES:
        assert r['air_model'][case]['cnn_ms'] == r['rmse'][case]['cnn_ms']
        assert _finite(r['air_model'][case][R.AIR_MODEL])
    assert 'trained with in-air windows' in tables
    assert r['training']['fused']['fusion']['air_learning_max_n'] is not None
    assert not list(out.glob('.*tmp*'))   # no partial outputs left behind


@pytest.mark.slow
def test_quick_ms_models_ignore_the_offset_raw_models_do_not(quick):
    _, r = quick
    for case in ('b', 'c'):
        rm = r['rmse'][case]
        assert rm['lpf'] > 1.5 and rm['cnn'] > 1.5 and rm['fnn'] > 1.5, rm   # 2 N offset
        assert rm['cnn_ms'] < 0.75 * rm['lpf'], rm
        assert rm['fnn_ms'] < 0.75 * rm['lpf'], rm


def test_patterns_are_evaluated_from_the_numbers():
    rmse = {'a': {'lpf': 0.2, 'fnn': 0.15, 'cnn': 0.1, 'fnn_ms': 0.3, 'cnn_ms': 0.3},
            'b': {'lpf': 2.0, 'fnn': 2.0, 'cnn': 2.0, 'fnn_ms': 0.4, 'cnn_ms': 0.6},
            'c': {'lpf': 2.0, 'fnn': 2.0, 'cnn': 2.0, 'fnn_ms': 0.4, 'cnn_ms': 0.4},
            'd': {'lpf': 0.2, 'fnn': 0.15, 'cnn': 0.1, 'fnn_ms': 0.3, 'cnn_ms': 0.2}}
    lb = {'c': {'0': 2.0, '1': 0.5, '2': 0.6, '3': 0.6, '4': 0.7, '5': 0.4}}
    p = R.patterns({'rmse': rmse, 'low_band_deletion': lb})
    assert p['a: CNN <= FNN <= LPF']['holds']
    assert p['b: FNN+MS <= 0.25 x LPF']['holds']
    assert not p['b: CNN+MS <= 0.25 x LPF']['holds']
    assert not p['d: CNN+MS worse than in a']['holds']
    assert p['c: low-band deletion k=1 at least 3x better than k=0']['holds']
    assert not p['c: low-band deletion k=4 at least 3x better than k=0']['holds']


def test_reproduce_refuses_bad_jobs(tmp_path):
    from grinding_force_estimator.errors import ConfigError
    with pytest.raises(ConfigError, match='jobs=0'):
        R.run(tmp_path / 'x', quick=True, jobs=0)


def test_air_dataset_is_in_air_only_labelled_zero_and_reused(tmp_path):
    from grinding_force_estimator import training as T
    out = R.air_dataset(tmp_path / 'air', trials=1, duration_s=3.0, seed=5,
                        progress=lambda m: None)
    manifest = (out / 'manifest.json').stat().st_mtime_ns
    (trial,) = T.load_trials(out, split='train')
    assert T.contact_end_indices(trial, 512, 1).size == 0      # never in contact
    air = T.air_end_indices(trial, 512, 1)
    assert air.size == trial.wrist.size - 511                 # every window is an air window
    assert abs(trial.reference).max() < 0.01                  # label: the reference, 0 N
    assert trial.wrist[1500:].std() > 0.01                    # the spindle runs, the tool moves
    assert R.air_dataset(out, trials=1, duration_s=3.0, seed=5) == out
    assert (out / 'manifest.json').stat().st_mtime_ns == manifest   # same settings: reused
