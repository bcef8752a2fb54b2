"""Frequency-analysis methods: raw CNN, STFT, MFCC, MS(all) and MS(LC) on every case."""

from grinding_force_estimator.experiments.common import rounded
from grinding_force_estimator.experiments.paper import CASES

#: Method -> the model that implements it.
METHODS = {'cnn': 'cnn', 'cnn_stft': 'cnn_stft', 'cnn_mfcc': 'cnn_mfcc',
           'cnn_ms_all': 'cnn_ms_all', 'cnn_ms_lc': 'cnn_ms'}
METHOD_TITLES = {'cnn': 'CNN', 'cnn_stft': 'CNN+STFT', 'cnn_mfcc': 'CNN+MFCC',
                 'cnn_ms_all': 'CNN+MS(all)', 'cnn_ms_lc': 'CNN+MS(LC)'}


def frequency_table(results):
    """``[case][method]``: RMSE [N] of each frequency-analysis method."""
    return {case: {meth: rounded(results[case][m]['overall']['rmse'])
                   for meth, m in METHODS.items()} for case in CASES}
