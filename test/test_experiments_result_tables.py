"""The experiments' report tables (experiments/cases, low_band, frequency, zero_pad, tared,
air) take each number from the right model: built from results in which every model has its
own RMSE."""

import pytest

from grinding_force_estimator.experiments import air, cases, frequency, low_band, tared, \
    zero_pad
from grinding_force_estimator.experiments.train_eval import model_specs, models_needed

CASES = ('a', 'b', 'c', 'd')


@pytest.fixture(scope='module')
def results():
    """``[case][model]``: RMSE = 10 x case index + model index / 100, MAE half of it, bias
    minus it, one trial per model with the RMSE."""
    names = sorted(set().union(*models_needed().values()))
    out = {}
    for ci, case in enumerate(CASES):
        out[case] = {}
        for mi, m in enumerate(names):
            v = 10 * ci + mi / 100
            out[case][m] = {'overall': {'rmse': v, 'mae': v / 2, 'max_error': 2 * v,
                                        'bias': -v},
                            'trials': {f'{case}_{m}': {'rmse': v}}}
    return out


def _rmse(results, case, model):
    return round(results[case][model]['overall']['rmse'], 4)


def test_every_needed_model_is_trained_or_derived():
    specs = model_specs({})
    for case, names in models_needed().items():
        assert names <= set(specs) | {'fused'}, (case, names - set(specs))
    assert specs[tared.TARED_MODEL]['labels'] == 'tared-sensor'
    assert specs[zero_pad.ZERO_PAD_MODEL]['pad_mode'] == 'constant'
    assert specs[air.AIR_MODEL]['air_data'] is True
    for k in (1, 2, 3, 4):
        assert specs[low_band.ablation_model(k)]['drop_low'] == k
    assert models_needed()['b'] >= set(frequency.METHODS.values())
    assert low_band.ablation_model(3) in models_needed()['c']
    assert low_band.ablation_model(3) not in models_needed()['b']


def test_case_tables(results):
    t = cases.error_tables(results)
    assert set(t) == {'rmse', 'mae', 'max_error'}
    for case in CASES:
        assert set(t['rmse'][case]) == set(cases.REPORT_MODELS)
        for m in cases.REPORT_MODELS:
            assert t['rmse'][case][m] == _rmse(results, case, m)
            assert t['mae'][case][m] == round(results[case][m]['overall']['mae'], 4)
    b = cases.bias_tables(results)
    assert b['bias']['c']['cnn'] == -_rmse(results, 'c', 'cnn')
    assert b['per_trial_rmse']['d']['fused'] == {'d_fused': _rmse(results, 'd', 'fused')}


def test_experiment_tables_pick_their_models(results):
    lb = low_band.low_band_table(results)
    assert set(lb) == set(low_band.ABLATION_CASES)
    assert lb['c']['0'] == _rmse(results, 'c', 'cnn_ms_all')
    assert lb['c']['5'] == _rmse(results, 'c', 'cnn_ms')
    assert lb['a']['2'] == _rmse(results, 'a', 'cnn_ms_drop2')
    fm = frequency.frequency_table(results)
    assert fm['b']['cnn_ms_lc'] == _rmse(results, 'b', 'cnn_ms')
    assert fm['b']['cnn_stft'] == _rmse(results, 'b', 'cnn_stft')
    zp = zero_pad.zero_pad_table(results)
    assert zp['d'] == {'cnn_ms_reflect': _rmse(results, 'd', 'cnn_ms'),
                       'cnn_ms_zero_pad': _rmse(results, 'd', zero_pad.ZERO_PAD_MODEL)}
    ts = tared.tared_table(results)['a']
    assert ts['cnn_ms_tared_sensor'] == _rmse(results, 'a', tared.TARED_MODEL)
    assert ts['ratio'] == round(results['a'][tared.TARED_MODEL]['overall']['rmse']
                                / results['a']['cnn_ms']['overall']['rmse'], 4)
    am = air.air_table(results)['c']
    assert am == {'cnn_ms': _rmse(results, 'c', 'cnn_ms'),
                  air.AIR_MODEL: _rmse(results, 'c', air.AIR_MODEL)}
