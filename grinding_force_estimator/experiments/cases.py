"""The paper's cases a) to d) with its models and the fused estimator: RMSE, MAE, maximum
error, bias and per-trial RMSE [N] on the test trials of Data1..Data4."""

from grinding_force_estimator.experiments.common import rounded
from grinding_force_estimator.experiments.paper import CASES, MAIN_MODELS

#: Models of the accuracy tables: the paper's and the fused estimator (not the paper's).
REPORT_MODELS = MAIN_MODELS + ('fused',)


def table(results, metric, models, cases=CASES):
    """``[case][model]``: the overall ``metric`` of each model on each case, rounded."""
    return {case: {m: rounded(results[case][m]['overall'][metric]) for m in models}
            for case in cases}


def error_tables(results):
    """``{'rmse', 'mae', 'max_error'}`` of :data:`REPORT_MODELS`, each ``[case][model]`` [N]."""
    return {metric: table(results, metric, REPORT_MODELS)
            for metric in ('rmse', 'mae', 'max_error')}


def bias_tables(results):
    """``{'bias': [case][model], 'per_trial_rmse': [case][model][trial]}`` [N]."""
    return {'bias': table(results, 'bias', REPORT_MODELS),
            'per_trial_rmse': {case: {m: {t: rounded(v['rmse']) for t, v in
                                          results[case][m]['trials'].items()}
                                      for m in REPORT_MODELS} for case in CASES}}
