"""Training the fused model kind and its training facts (training.py, ``gfe train``): the
metadata for the fused gate and the validity checks, a fused model from an existing CNN+MS
file, tared-sensor labels, in-air learning. Tiny synthetic datasets, a few epochs: seconds."""

import numpy as np
import pytest

from grinding_force_estimator.training.dataset import load_trials, tared_sensor_label, with_labels
from grinding_force_estimator.training.facts import MIN_CONTACT_GATE_N
from grinding_force_estimator.training.windows import cached_window_set, window_set
from grinding_force_estimator.training import trainer as T
from grinding_force_estimator.cli import main
from grinding_force_estimator.estimator.model_file import load_model
from grinding_force_estimator.training.network import build_estimator
from grinding_force_estimator.estimator.model_file import save_model


KEYS = ('label_min_n', 'label_max_n', 'spindle_hz_range', 'lateral_max_n', 'air_level_n')


def test_train_fused_writes_a_fused_file_with_the_training_facts(syn_fused):
    est = load_model(syn_fused)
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
    assert est.fusion.contact_threshold_n >= MIN_CONTACT_GATE_N
    assert est.fusion.contact_threshold_n <= max(0.5, tr['air_level_n'] + 0.3) + 1e-9
    from grinding_force_estimator.estimator.diagnosis import ValidityConfig
    vc = ValidityConfig.from_training(tr)
    assert (vc.spindle_hz_min, vc.spindle_hz_max) == (lo, hi)


def test_every_ms_model_records_the_training_facts(syn_data, tmp_path):
    est, tr = T.train_on_dataset(syn_data, 'fnn_ms', epochs=1, validation=False, cache=False,
                                 progress=lambda m: None)
    assert all(tr.get(k) is not None for k in KEYS if k != 'lateral_max_n'), tr
    ws = window_set(load_trials(syn_data, 'train'), est.feature_config, 64)
    assert tr['label_max_n'] == pytest.approx(float(ws.y.max()))


def test_train_fused_from_an_existing_cnn_ms_file_reuses_its_network(syn_data, tmp_path):
    ms = tmp_path / 'cnn_ms.npz'
    assert main(['train', '--data', str(syn_data), '--model', 'cnn_ms', '--epochs', '1',
                 '--out', str(ms)]) == 0
    out = tmp_path / 'fused.pt'
    assert main(['train', '--data', str(syn_data), '--model', 'fused', '--from', str(ms),
                 '--out', str(out)]) == 0
    a, b = load_model(ms), load_model(out)
    x = np.random.default_rng(0).normal(size=(3,) + a.feature_config.shape)
    np.testing.assert_array_equal(a.predict_features(x), b.predict_features(x))
    assert b.meta['training']['from_model'] == ms.name      # a name, not this machine's path


def test_train_from_refuses_a_non_cnn_ms_file(syn_data, tmp_path, capsys):
    lpf = save_model(tmp_path / 'lpf.pt', build_estimator('lpf'))
    code = main(['train', '--data', str(syn_data), '--model', 'fused', '--from', str(lpf),
                 '--out', str(tmp_path / 'f.pt')])
    assert code == 2 and "'lpf'" in capsys.readouterr().err
    assert not (tmp_path / 'f.pt').exists()


def test_tared_sensor_labels_are_the_zero_phase_low_pass_of_the_wrist(syn_data):
    from scipy.signal import butter, filtfilt
    trial = load_trials(syn_data, 'train')[0]
    labelled = with_labels([trial], 'tared-sensor')[0]
    b, a = butter(2, 5.0, fs=1000.0)
    np.testing.assert_allclose(labelled.reference, filtfilt(b, a, trial.wrist), atol=1e-12)
    assert not np.allclose(labelled.reference, trial.reference, atol=0.05)
    # zero phase: a low-passed step is centred on the step, not delayed
    step = np.r_[np.zeros(1000), np.ones(1000)]
    assert tared_sensor_label(step)[1000] == pytest.approx(0.5, abs=0.05)


def test_train_with_tared_sensor_labels_records_them_and_trains_on_them(syn_data, tmp_path):
    est, tr = T.train_on_dataset(syn_data, 'cnn_ms', epochs=1, validation=False,
                                 labels='tared-sensor', progress=lambda m: None)
    assert tr['labels'] == 'tared-sensor' and 'wrist' in tr['label']
    trials = with_labels(load_trials(syn_data, 'train'), 'tared-sensor')
    ws = window_set(trials, est.feature_config, 64)
    assert tr['label_max_n'] == pytest.approx(float(ws.y.max()))
    # the feature cache keeps the label sources apart
    cached = cached_window_set(syn_data, trials, est.feature_config, 64,
                                 labels='tared-sensor')
    plain = cached_window_set(syn_data, load_trials(syn_data, 'train'), est.feature_config,
                                64)
    np.testing.assert_allclose(cached.y, ws.y)
    assert not np.allclose(cached.y, plain.y, atol=0.05)


def test_unknown_labels_are_refused(syn_data):
    from grinding_force_estimator.errors import ConfigError
    with pytest.raises(ConfigError, match="labels='worktable'"):
        T.train_on_dataset(syn_data, 'cnn_ms', epochs=1, labels='worktable')


def test_fused_model_of_an_air_trained_network_learns_in_the_air(syn_data, tmp_path):
    from grinding_force_estimator.estimator import fusion_config as F
    est, tr = T.train_on_dataset(syn_data, 'fused', air_windows=True, epochs=1, cache=False,
                                 progress=lambda m: None)
    assert tr['air_windows'] is True
    assert est.fusion.air_zero and not F.config_from_training({}).air_zero
    # no validation trials in this tiny dataset: no val RMSE, hence no deadband
    assert tr['val_rmse'] is None and est.fusion.offset_deadband_n == 0.0
    plain, _ = T.train_on_dataset(syn_data, 'fused', epochs=1, cache=False,
                                  progress=lambda m: None)
    assert plain.fusion.air_learning_max_n == -float('inf') and not plain.fusion.air_zero


def test_refused_rewraps_a_fused_model_with_todays_fusion_from_its_own_facts():
    import dataclasses
    from grinding_force_estimator.errors import ConfigError
    from grinding_force_estimator.estimator.model_file import load_model, shipped_model_path
    from grinding_force_estimator.estimator.runtime import make_fused
    from grinding_force_estimator.estimator.fusion_config import HOP_SCHEDULE
    from grinding_force_estimator.training.facts import FUSED_FACTS, fused_config, refused
    ms = load_model(shipped_model_path('cnn_ms.npz'))
    old = make_fused(ms, dataclasses.replace(fused_config(ms.meta['training']),
                                             track_tau_s=99.0))
    old.meta['training'] = dict(ms.meta['training'], label_p1_n=0.4, kind='fused',
                                fusion={'stale': 1})
    new = refused(old, ms)
    assert new.fusion == fused_config(new.meta['training']) and new.fusion.air_zero
    assert new.fusion.track_tau_s != 99.0 and 'fusion' not in new.meta['training']
    assert new.meta['training']['label_p1_n'] == 0.4 and 'label_p1_n' in FUSED_FACTS
    assert new.fusion.contact_threshold_n == pytest.approx(0.4)
    # the MS schedule is the model's own (checked per model), kept unless overridden
    assert (new.fusion.ms_every, new.fusion.ms_delay) == (1, 0)
    hop = refused(new, ms, **HOP_SCHEDULE)
    assert (hop.fusion.ms_every, hop.fusion.ms_delay) == (32, 15)
    assert refused(hop, ms).fusion == hop.fusion
    with pytest.raises(ConfigError, match="needs a fused and a cnn_ms model, not 'cnn_ms'"):
        refused(ms, ms)
    other = make_fused(ms)
    other.weights = {k: v + 1.0 for k, v in ms.weights.items()}
    with pytest.raises(ConfigError, match='the weights differ'):
        refused(other, ms)
