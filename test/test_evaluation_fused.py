"""Evaluating the stateful model kinds (evaluation.py, ``gfe evaluate``): a fused or low-pass
model runs over the whole trial, so its state comes from the trial, and is scored at the
window ends. Tiny synthetic dataset, a fused model of 2 epochs."""

import json

import numpy as np
import pytest

from grinding_force_estimator.training.dataset import load_trials
from grinding_force_estimator.evaluation import evaluate as E
from grinding_force_estimator.cli import main
from grinding_force_estimator.estimator.model_file import load_model
from grinding_force_estimator.training.network import build_estimator
from grinding_force_estimator.estimator.runtime import STATEFUL_KINDS



@pytest.mark.parametrize('kind', STATEFUL_KINDS)
def test_evaluate_runs_stateful_kinds_over_the_whole_trial(syn_data, syn_fused, kind):
    est = load_model(syn_fused) if kind == 'fused' else build_estimator('lpf')
    trial = load_trials(syn_data, 'test')[0]
    end, ref, out = E.trial_estimates({'m': est}, trial, stride=7)
    whole = est.estimate_signal(trial.wrist)
    assert whole.size == trial.wrist.size            # warmup_samples == 0
    # evaluation runs the node's stream (EstimatorStream's arithmetic, the network in batches
    # of batch_pipeline.BATCH); estimate_signal filters and batches differently: rounding only
    np.testing.assert_allclose(out['m'], whole[end], rtol=0, atol=1e-12)
    # a fresh run over the windows alone would differ: the state comes from the whole trial
    if kind == 'fused':
        late = est.estimate_signal(trial.wrist[end[0]:])
        assert not np.allclose(late[:50], whole[end[0]:end[0] + 50])


def test_gfe_evaluate_scores_a_fused_file(syn_data, syn_fused, tmp_path):
    js = tmp_path / 'm.json'
    assert main(['evaluate', '--model', str(syn_fused), '--data', str(syn_data), '--json',
                 str(js), '--stride', '16']) == 0
    r = json.loads(js.read_text())
    assert r['kind'] == 'fused' and r['overall']['rmse'] > 0 and r['overall']['n'] > 10
