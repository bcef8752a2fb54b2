"""The paper's experiment: its four test cases, its five models, its numbers (DESIGN-NOTES
section 1) and its qualitative claims checked on a report (:func:`patterns`)."""

from grinding_force_estimator.experiments.low_band import ABLATION_K

#: Case -> the dataset of its test trials.
CASES = {'a': 'data1', 'b': 'data2', 'c': 'data3', 'd': 'data4'}
CASE_TITLES = {'a': 'a) Data1: plain grinding', 'b': 'b) Data2: +2 N offset (software)',
               'c': 'c) Data3: 2 N weight at offset acquisition',
               'd': 'd) Data4: XY motion after contact'}
MAIN_MODELS = ('lpf', 'fnn', 'cnn', 'fnn_ms', 'cnn_ms')
MODEL_TITLES = {'lpf': 'LPF', 'fnn': 'FNN', 'cnn': 'CNN', 'fnn_ms': 'FNN+MS',
                'cnn_ms': 'CNN+MS', 'fused': 'fused'}

#: The paper's RMSE [N] (DESIGN-NOTES section 1). Frequency-method values the notes do not give
#: are None; CNN and CNN+MS(LC) are the main table's CNN and CNN+MS, MS(all) is the ablation's
#: "none removed".
PAPER = {
    'rmse': {
        'a': {'lpf': 0.153, 'fnn': 0.107, 'cnn': 0.081, 'fnn_ms': 0.141, 'cnn_ms': 0.147},
        'b': {'lpf': 1.93, 'fnn': 1.49, 'cnn': 1.48, 'fnn_ms': 0.262, 'cnn_ms': 0.272},
        'c': {'lpf': 1.91, 'fnn': 1.57, 'cnn': 1.56, 'fnn_ms': 0.285, 'cnn_ms': 0.286},
        'd': {'lpf': 0.478, 'fnn': 0.376, 'cnn': 0.369, 'fnn_ms': 0.712, 'cnn_ms': 0.655},
    },
    'low_band_deletion': {
        'a': {'0': 0.074, '1': 0.143, '2': 0.170, '3': 0.165, '4': 0.151, '5': 0.147},
        'c': {'0': 1.94, '1': 0.292, '2': 0.275, '3': 0.287, '4': 0.289, '5': 0.286},
    },
    'frequency_methods': {
        case: {'cnn': v['cnn'], 'cnn_stft': None, 'cnn_mfcc': None,
               'cnn_ms_all': {'a': 0.074, 'c': 1.94}.get(case), 'cnn_ms_lc': v['cnn_ms']}
        for case, v in {
            'a': {'cnn': 0.081, 'cnn_ms': 0.147}, 'b': {'cnn': 1.48, 'cnn_ms': 0.272},
            'c': {'cnn': 1.56, 'cnn_ms': 0.286}, 'd': {'cnn': 0.369, 'cnn_ms': 0.655}}.items()},
    'hysteresis': {'pushes': 9, 'push_n': 100.0, 'residual_mean_n': 4.31,
                   'residual_variance_n2': 1.54},
}


def patterns(report):
    """The paper's qualitative claims, checked on ``report``: ``{name: {'holds', 'detail'}}``."""
    r = report['rmse']
    out = {}

    def add(name, ok, detail):
        out[name] = {'holds': bool(ok), 'detail': detail}

    a = r['a']
    add('a: CNN <= FNN <= LPF', a['cnn'] <= a['fnn'] <= a['lpf'],
        f'CNN {a["cnn"]:.3f}, FNN {a["fnn"]:.3f}, LPF {a["lpf"]:.3f} N')
    for case in ('b', 'c'):
        c = r[case]
        for m in ('fnn_ms', 'cnn_ms'):
            add(f'{case}: {MODEL_TITLES[m]} <= 0.25 x LPF', c[m] <= 0.25 * c['lpf'],
                f'{c[m]:.3f} vs 0.25 x {c["lpf"]:.3f} = {0.25 * c["lpf"]:.3f} N')
            add(f'{case}: {MODEL_TITLES[m]} <= 0.3 x CNN', c[m] <= 0.3 * c['cnn'],
                f'{c[m]:.3f} vs 0.3 x {c["cnn"]:.3f} = {0.3 * c["cnn"]:.3f} N')
    add('d: CNN+MS worse than in a', r['d']['cnn_ms'] > r['a']['cnn_ms'],
        f'd {r["d"]["cnn_ms"]:.3f} vs a {r["a"]["cnn_ms"]:.3f} N')
    lb = report['low_band_deletion']['c']
    for k in ABLATION_K[1:]:
        add(f'c: low-band deletion k={k} at least 3x better than k=0',
            3 * lb[str(k)] <= lb['0'], f'k={k} {lb[str(k)]:.3f} vs k=0 {lb["0"]:.3f} N')
    return out
