"""Zero padding: CNN+MS(LC) with the package's default zero padding of the STFT frames beside
the reflection padding the reproduction's spectral models use (this shows why)."""

from grinding_force_estimator.experiments.common import rounded
from grinding_force_estimator.experiments.paper import CASES

#: CNN+MS(LC) with zero padding of the STFT frames.
ZERO_PAD_MODEL = 'cnn_ms_zero_pad'


def zero_pad_table(results):
    """``[case] {'cnn_ms_reflect', 'cnn_ms_zero_pad'}``: RMSE [N] with either padding."""
    return {case: {'cnn_ms_reflect': rounded(results[case]['cnn_ms']['overall']['rmse']),
                   'cnn_ms_zero_pad': rounded(results[case][ZERO_PAD_MODEL]['overall']['rmse'])}
            for case in CASES}
