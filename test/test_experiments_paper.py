"""The paper's claims (experiments/paper.py): evaluated from the numbers, on constructed
tables and on the committed full run."""

import json

from grinding_force_estimator.experiments.paper import patterns

from conftest_ros import REPO


def test_patterns_are_evaluated_from_the_numbers():
    rmse = {'a': {'lpf': 0.2, 'fnn': 0.15, 'cnn': 0.1, 'fnn_ms': 0.3, 'cnn_ms': 0.3},
            'b': {'lpf': 2.0, 'fnn': 2.0, 'cnn': 2.0, 'fnn_ms': 0.4, 'cnn_ms': 0.6},
            'c': {'lpf': 2.0, 'fnn': 2.0, 'cnn': 2.0, 'fnn_ms': 0.4, 'cnn_ms': 0.4},
            'd': {'lpf': 0.2, 'fnn': 0.15, 'cnn': 0.1, 'fnn_ms': 0.3, 'cnn_ms': 0.2}}
    lb = {'c': {'0': 2.0, '1': 0.5, '2': 0.6, '3': 0.6, '4': 0.7, '5': 0.4}}
    p = patterns({'rmse': rmse, 'low_band_deletion': lb})
    assert len(p) == 15
    assert p['a: CNN <= FNN <= LPF']['holds']
    assert p['b: FNN+MS <= 0.25 x LPF']['holds']
    assert not p['b: CNN+MS <= 0.25 x LPF']['holds']
    assert not p['d: CNN+MS worse than in a']['holds']
    assert p['c: low-band deletion k=1 at least 3x better than k=0']['holds']
    assert not p['c: low-band deletion k=4 at least 3x better than k=0']['holds']
    assert p['b: CNN+MS <= 0.25 x LPF']['detail'] == '0.600 vs 0.25 x 2.000 = 0.500 N'
    rmse['a']['fnn'] = 0.25                                   # FNN worse than the LPF
    assert not patterns({'rmse': rmse, 'low_band_deletion': lb})['a: CNN <= FNN <= LPF'][
        'holds']


def test_the_committed_run_states_the_claims_its_numbers_make():
    report = json.loads((REPO / 'results' / 'full' / 'report.json').read_text())
    assert patterns(report) == report['patterns']
