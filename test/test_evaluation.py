"""Evaluation: metrics, the same samples for every model, the low-pass over the whole trial;
the streamed evaluation of bags equals the in-memory one whatever the chunk size."""

import json

import numpy as np
import pytest

from grinding_force_estimator.training.dataset import Trial, contact_end_indices, load_trials
from grinding_force_estimator.training.synthetic import synthetic_trial, write_synthetic_dataset
from grinding_force_estimator.evaluation import evaluate as E
from grinding_force_estimator.evaluation.metrics import metrics
from grinding_force_estimator.training import trainer as T
from grinding_force_estimator.errors import InputError
from grinding_force_estimator.estimator.filters import LowPassFilter
from grinding_force_estimator.training.network import build_estimator


def test_metrics_values():
    m = metrics([1.0, 2.0, 4.0], [1.0, 1.0, 1.0])
    assert m['rmse'] == pytest.approx(np.sqrt((0 + 1 + 9) / 3))
    assert m['mae'] == pytest.approx(4 / 3)
    assert m['max_error'] == pytest.approx(3.0)
    assert m['n'] == 3


def test_same_samples_for_every_model_and_lpf_over_whole_trial():
    trial = synthetic_trial(seconds=2.5, offset_n=1.0)
    ests = {'lpf': build_estimator('lpf'),
            'cnn_ms': build_estimator('cnn_ms', T.model_feature_config('cnn_ms')),
            'fnn': build_estimator('fnn')}
    end, ref, out = E.trial_estimates(ests, trial, stride=7)
    np.testing.assert_array_equal(end, contact_end_indices(trial, 512, 7))
    np.testing.assert_array_equal(ref, trial.reference[end])
    assert all(v.shape == end.shape for v in out.values())
    np.testing.assert_allclose(out['lpf'], LowPassFilter(5.0).filter(trial.wrist)[end])
    # the window models equal their own single-window estimates
    i = len(end) // 3
    w = trial.wrist[end[i] - 511:end[i] + 1]
    assert out['cnn_ms'][i] == pytest.approx(ests['cnn_ms'].estimate_window(w), abs=1e-6)
    assert out['fnn'][i] == pytest.approx(ests['fnn'].estimate_window(w), abs=1e-9)


def test_evaluate_trials_overall_pools_samples():
    trials = [synthetic_trial(f't{i}', seconds=2.0, seed=i) for i in range(2)]
    result = E.evaluate_trials({'lpf': build_estimator('lpf')}, trials, stride=3)['lpf']
    n = [result['trials'][t.name]['n'] for t in trials]
    assert result['overall']['n'] == sum(n)
    pooled = np.sqrt(sum(result['trials'][t.name]['rmse'] ** 2 * k for t, k in zip(trials, n))
                     / sum(n))
    assert result['overall']['rmse'] == pytest.approx(pooled)


def test_no_contact_windows_is_a_clean_error():
    trial = synthetic_trial(seconds=2.0)
    trial.contact_ns = (0, 10)
    with pytest.raises(InputError, match='no contact-phase windows'):
        E.evaluate_trials({'lpf': build_estimator('lpf')}, [trial])


def test_cli_evaluate_json(tmp_path):
    from grinding_force_estimator.cli import main
    ds = write_synthetic_dataset(tmp_path / 'ds', n_train=1, n_test=2, seconds=2.0,
                                   offset_n=2.0)
    model = tmp_path / 'lpf.npz'
    assert main(['train', '--data', str(ds), '--model', 'lpf', '--out', str(model)]) == 0
    assert main(['evaluate', '--model', str(model), '--data', str(ds), '--json',
                 str(tmp_path / 'r.json'), '--stride', '4']) == 0
    r = json.loads((tmp_path / 'r.json').read_text())
    assert set(r['trials']) == {'test_000', 'test_001'}
    # the 2 N offset of the test trials shows up in the low-pass's error
    assert 1.5 < r['overall']['rmse'] < 2.5 and r['overall']['bias'] > 1.5
    assert main(['evaluate', '--model', str(tmp_path / 'none.pt'), '--data', str(ds)]) == 2


@pytest.mark.parametrize('labels', ['reference', 'tared-sensor'])
def test_streamed_bags_equal_trials_in_memory_whatever_the_chunk(tmp_path, labels):
    ds = write_synthetic_dataset(tmp_path / 'ds', n_train=0, n_test=2, seconds=6.0)
    ests = {'lpf': build_estimator('lpf'),
            'cnn_ms': build_estimator('cnn_ms', T.model_feature_config('cnn_ms'))}
    want = E.evaluate_trials(ests, load_trials(ds, split='test', labels=labels), stride=2)
    for chunk in (None, 2500, 777):     # messages per chunk (wrist and reference together)
        got = E.evaluate_dataset(ests, ds, stride=2, labels=labels, chunk=chunk)
        for name in ests:
            for key in ('rmse', 'mae', 'max_error', 'bias'):
                assert got[name]['overall'][key] == pytest.approx(
                    want[name]['overall'][key], rel=1e-12, abs=1e-12), (chunk, name, key)
            assert got[name]['overall']['n'] == want[name]['overall']['n'] > 2000
            assert got[name]['trials'].keys() == want[name]['trials'].keys()


def test_streamed_evaluation_refuses_another_rate(tmp_path):
    from grinding_force_estimator.io import bags
    ds = write_synthetic_dataset(tmp_path / 'ds', n_train=0, n_test=1, seconds=3.0)
    bag = ds / 'test' / 'test_000'
    data = bags.read_bag(bag, require=())
    half = {k: bags.WrenchSeries(v.stamps_ns[::2], v.values[::2], v.frame_id)
            for k, v in data.series.items()}
    bags.write_bag(bag, half, metadata=data.metadata, overwrite=True)
    with pytest.raises(InputError, match=r"test_000' topic /ft_sensor/wrench: the stream is at "
                                         r"500\.0 Hz but the model 'lpf' needs 1000 Hz"):
        E.evaluate_dataset({'m': build_estimator('lpf')}, ds)


def test_trial_level_from_the_commands():
    assert E.trial_level_n({'kind': 'hold', 'force_command_n': 3.5, 'z_command_mm': -2.0}) \
        == 6.5
    assert E.trial_level_n({'force_command_n': 3.5, 'z_command_mm': 1.0}) == 2.0
    assert E.trial_level_n({'kind': 'profile', 'force_command_n': 0.0,
                            'z_command_mm': 0.0}) is None
    assert E.trial_level_n({'z_command_mm': 1.0}) is None        # synthetic: no command
    assert E.trial_level_n(None) is None


def test_per_level_pools_by_level_and_reports_the_trial_spread():
    # three trials at 2 N (one shifted by +0.3 N), one at 5 N, one without a level
    trials, shifts = [], {}
    for i, (level, shift) in enumerate([(2.0, 0.0), (2.0, 0.3), (2.0, 0.0), (5.0, -0.2),
                                        (None, 0.0)]):
        t = synthetic_trial(f't{i}', seconds=2.0, seed=0)   # the same force in every trial
        meta = {'kind': 'hold', 'force_command_n': level, 'z_command_mm': 0.0} \
            if level is not None else {'kind': 'profile'}
        trials.append(Trial(t.name, 'test', t.reference + shift, t.reference, t.stamps_ns,
                              t.contact_ns, meta))
        shifts[t.name] = shift
    est = build_estimator('lpf')
    result = E.evaluate_trials({'lpf': est}, trials, stride=5)
    rows = E.per_level(result, trials)['lpf']
    assert list(rows) == [2.0, 5.0, None]
    r2 = rows[2.0]
    per = [result['lpf']['trials'][f't{i}'] for i in range(3)]
    n = np.array([m['n'] for m in per])
    assert r2['trials'] == 3 and r2['n'] == n.sum()
    assert r2['bias'] == pytest.approx(np.sum(n * [m['bias'] for m in per]) / n.sum())
    assert r2['rmse'] == pytest.approx(np.sqrt(np.sum(n * np.array([m['rmse'] for m in per])
                                                      ** 2) / n.sum()))
    # the low-pass of a shifted copy is off by the shift (plus its lag, the same in all)
    assert r2['trial_bias_sd'] == pytest.approx(np.std([m['bias'] for m in per], ddof=1))
    assert r2['trial_bias_sd'] == pytest.approx(np.std([0, 0.3, 0], ddof=1), abs=1e-6)
    assert rows[5.0]['bias'] == pytest.approx(per[0]['bias'] - 0.2, abs=1e-6)
    assert rows[5.0]['trial_bias_sd'] is None
    lines = E.per_level_lines(E.per_level(result, trials))
    assert lines[2].split()[:2] == ['2', '3'] and 'mixed' in lines[-1]
    assert f'{rows[5.0]["rmse"]:.3f} / {rows[5.0]["bias"]:+.3f}' in lines[3]
