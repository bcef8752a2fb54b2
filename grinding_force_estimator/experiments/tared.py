"""Training without a reference sensor: CNN+MS(LC) trained with tared-sensor labels (the
zero-phase low-pass of the tared wrist force) beside the one trained with the reference."""

from grinding_force_estimator.experiments.common import rounded
from grinding_force_estimator.experiments.paper import CASES

#: CNN+MS(LC) trained with tared-sensor labels (no reference sensor).
TARED_MODEL = 'cnn_ms_tared'


def tared_table(results):
    """``[case] {'cnn_ms_reference', 'cnn_ms_tared_sensor', 'ratio'}``: RMSE [N] of CNN+MS(LC)
    trained with reference labels and with tared-sensor labels, and their ratio."""
    out = {}
    for case in CASES:
        ref = results[case]['cnn_ms']['overall']['rmse']
        tared = results[case][TARED_MODEL]['overall']['rmse']
        out[case] = {'cnn_ms_reference': rounded(ref), 'cnn_ms_tared_sensor': rounded(tared),
                     'ratio': rounded(tared / ref) if ref else None}
    return out
