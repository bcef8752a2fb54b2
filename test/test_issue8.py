"""Issue 8 (beyond the paper), pipeline side: the fused model kind in train/evaluate, training
metadata for the fused gate and the validity checks, tared-sensor labels, and the lag test's
step indices. Tiny synthetic datasets, a few epochs: seconds."""

import json

import numpy as np
import pytest

from grinding_force_estimator import evaluation as E
from grinding_force_estimator import training as T
from grinding_force_estimator.cli import main
from grinding_force_estimator.models import STATEFUL_KINDS, build_estimator, load_model

KEYS = ('label_min_n', 'label_max_n', 'spindle_hz_range', 'lateral_max_n', 'air_level_n')


@pytest.fixture(scope='module')
def dataset(tmp_path_factory):
    return T.write_synthetic_dataset(tmp_path_factory.mktemp('issue8') / 'data', n_train=4,
                                     n_test=2, seconds=3.0)


@pytest.fixture(scope='module')
def fused_file(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp('fused') / 'fused.pt'
    assert main(['train', '--data', str(dataset), '--model', 'fused', '--epochs', '2',
                 '--out', str(out)]) == 0
    return out


def test_train_fused_writes_a_fused_file_with_the_training_facts(fused_file):
    est = load_model(fused_file)
    assert est.kind == 'fused' and est.warmup_samples == 0
    tr = est.meta['training']
    for key in KEYS:
        assert tr.get(key) is not None, key
    assert tr['labels'] == 'reference' and tr['ms_kind'] == 'cnn_ms'
    assert tr['label_min_n'] < tr['label_max_n']
    lo, hi = tr['spindle_hz_range']
    assert 0 < lo <= hi < 500
    # the gate and the force range come from the training facts
    assert est.fusion.force_min_n == pytest.approx(tr['label_min_n'])
    assert est.fusion.force_max_n == pytest.approx(tr['label_max_n'])
    assert est.fusion.contact_threshold_n >= T.MIN_CONTACT_GATE_N
    assert est.fusion.contact_threshold_n <= max(0.5, tr['air_level_n'] + 0.3) + 1e-9
    from grinding_force_estimator.diagnosis import ValidityConfig
    vc = ValidityConfig.from_training(tr)
    assert (vc.spindle_hz_min, vc.spindle_hz_max) == (lo, hi)


def test_every_ms_model_records_the_training_facts(dataset, tmp_path):
    est, tr = T.train_on_dataset(dataset, 'fnn_ms', epochs=1, validation=False, cache=False,
                                 progress=lambda m: None)
    assert all(tr.get(k) is not None for k in KEYS if k != 'lateral_max_n'), tr
    ws = T.window_set(T.load_trials(dataset, 'train'), est.feature_config, 64)
    assert tr['label_max_n'] == pytest.approx(float(ws.y.max()))


def test_train_fused_from_an_existing_cnn_ms_file_reuses_its_network(dataset, tmp_path):
    ms = tmp_path / 'cnn_ms.pt'
    assert main(['train', '--data', str(dataset), '--model', 'cnn_ms', '--epochs', '1',
                 '--out', str(ms)]) == 0
    out = tmp_path / 'fused.pt'
    assert main(['train', '--data', str(dataset), '--model', 'fused', '--from', str(ms),
                 '--out', str(out)]) == 0
    a, b = load_model(ms), load_model(out)
    x = np.random.default_rng(0).normal(size=(3,) + a.feature_config.shape)
    np.testing.assert_array_equal(a.predict_features(x), b.predict_features(x))
    assert b.meta['training']['from_model'] == str(ms.resolve())


def test_train_from_refuses_a_non_cnn_ms_file(dataset, tmp_path, capsys):
    lpf = build_estimator('lpf').save(tmp_path / 'lpf.pt')
    code = main(['train', '--data', str(dataset), '--model', 'fused', '--from', str(lpf),
                 '--out', str(tmp_path / 'f.pt')])
    assert code == 2 and "'lpf'" in capsys.readouterr().err
    assert not (tmp_path / 'f.pt').exists()


@pytest.mark.parametrize('kind', STATEFUL_KINDS)
def test_evaluate_runs_stateful_kinds_over_the_whole_trial(dataset, fused_file, kind):
    est = load_model(fused_file) if kind == 'fused' else build_estimator('lpf')
    trial = T.load_trials(dataset, 'test')[0]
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


def test_gfe_evaluate_scores_a_fused_file(dataset, fused_file, tmp_path):
    js = tmp_path / 'm.json'
    assert main(['evaluate', '--model', str(fused_file), '--data', str(dataset), '--json',
                 str(js), '--stride', '16']) == 0
    r = json.loads(js.read_text())
    assert r['kind'] == 'fused' and r['overall']['rmse'] > 0 and r['overall']['n'] > 10


def test_tared_sensor_labels_are_the_zero_phase_low_pass_of_the_wrist(dataset):
    from scipy.signal import butter, filtfilt
    trial = T.load_trials(dataset, 'train')[0]
    labelled = T.with_labels([trial], 'tared-sensor')[0]
    b, a = butter(2, 5.0, fs=1000.0)
    np.testing.assert_allclose(labelled.reference, filtfilt(b, a, trial.wrist), atol=1e-12)
    assert not np.allclose(labelled.reference, trial.reference, atol=0.05)
    # zero phase: a low-passed step is centred on the step, not delayed
    step = np.r_[np.zeros(1000), np.ones(1000)]
    assert T.tared_sensor_label(step)[1000] == pytest.approx(0.5, abs=0.05)


def test_train_with_tared_sensor_labels_records_them_and_trains_on_them(dataset, tmp_path):
    est, tr = T.train_on_dataset(dataset, 'cnn_ms', epochs=1, validation=False,
                                 labels='tared-sensor', progress=lambda m: None)
    assert tr['labels'] == 'tared-sensor' and 'wrist' in tr['label']
    trials = T.with_labels(T.load_trials(dataset, 'train'), 'tared-sensor')
    ws = T.window_set(trials, est.feature_config, 64)
    assert tr['label_max_n'] == pytest.approx(float(ws.y.max()))
    # the feature cache keeps the label sources apart
    cached = T.cached_window_set(dataset, trials, est.feature_config, 64,
                                 labels='tared-sensor')
    plain = T.cached_window_set(dataset, T.load_trials(dataset, 'train'), est.feature_config,
                                64)
    np.testing.assert_allclose(cached.y, ws.y)
    assert not np.allclose(cached.y, plain.y, atol=0.05)


def test_unknown_labels_are_refused(dataset):
    from grinding_force_estimator.errors import ConfigError
    with pytest.raises(ConfigError, match="labels='worktable'"):
        T.train_on_dataset(dataset, 'cnn_ms', epochs=1, labels='worktable')


def test_fused_model_of_an_air_trained_network_learns_in_the_air(dataset, tmp_path):
    from grinding_force_estimator import fusion as F
    est, tr = T.train_on_dataset(dataset, 'fused', air_windows=True, epochs=1, cache=False,
                                 progress=lambda m: None)
    assert tr['air_windows'] is True
    assert est.fusion.air_learning_max_n == F.AIR_LEARNING_MAX_N
    # no validation trials in this tiny dataset: no val RMSE, hence no deadband
    assert tr['val_rmse'] is None and est.fusion.offset_deadband_n == 0.0
    plain, _ = T.train_on_dataset(dataset, 'fused', epochs=1, cache=False,
                                  progress=lambda m: None)
    assert plain.fusion.air_learning_max_n == -float('inf')


def test_the_committed_full_run_meets_the_issue8_targets():
    """results/full/report.json (the committed full run, one consistent regeneration): fused
    RMSE a) <= 1.2x CNN, b) and c) <= 1.2x CNN+MS, d) <= 1.2x min(CNN, CNN+MS), and the fused
    90 % delay on the force steps no worse than the 5 Hz low-pass's."""
    from pathlib import Path
    report = json.loads((Path(__file__).resolve().parents[1] / 'results' / 'full'
                         / 'report.json').read_text())
    assert report['mode'] == 'full'
    rmse = report['rmse']
    assert rmse['a']['fused'] <= 1.2 * rmse['a']['cnn']
    for case in ('b', 'c'):
        assert rmse[case]['fused'] <= 1.2 * rmse[case]['cnn_ms'], case
    assert rmse['d']['fused'] <= 1.2 * min(rmse['d']['cnn'], rmse['d']['cnn_ms'])
    lag = report['lag']
    assert lag['fused']['steps'] == lag['lpf']['steps'] >= 12
    assert lag['fused']['delay_90_s'] <= lag['lpf']['delay_90_s']
    # the report's fused model is the one with the offset decision (hysteresis, fade)
    assert report['training']['fused']['fusion']['offset_fade_s'] > 0
