"""Low-band deletion: CNN+MS with the k = 0..5 lowest mel bands removed, cases a) and c)."""

from grinding_force_estimator.experiments.common import rounded

ABLATION_CASES = ('a', 'c')
ABLATION_K = (0, 1, 2, 3, 4, 5)


def ablation_model(k):
    """Name of the model of the low-band deletion with ``k`` bands removed."""
    return {0: 'cnn_ms_all', 5: 'cnn_ms'}.get(k, f'cnn_ms_drop{k}')


def low_band_table(results):
    """``[case][str(k)]``: RMSE [N] with the ``k`` lowest mel bands removed."""
    return {case: {str(k): rounded(results[case][ablation_model(k)]['overall']['rmse'])
                   for k in ABLATION_K} for case in ABLATION_CASES}
