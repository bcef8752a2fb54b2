"""Training: contact-phase windows, labels at the window's last sample, normalisation from the
training data, determinism, caching, the model file's metadata and clean errors."""

import json

import numpy as np
import pytest

from grinding_force_estimator.training.dataset import (air_end_indices, contact_end_indices,
                                                       load_trials, manifest_hash,
                                                       tared_sensor_label)
from grinding_force_estimator.training.synthetic import synthetic_trial, write_synthetic_dataset
from grinding_force_estimator.training.windows import CACHE_DIRNAME, cached_window_set, window_set
from grinding_force_estimator.training import trainer as T
from grinding_force_estimator.errors import BagError, ConfigError, InputError
from grinding_force_estimator.estimator.features import features
from grinding_force_estimator.estimator.model_file import load_model
from grinding_force_estimator.io import topics


@pytest.fixture(scope='module')
def dataset(tmp_path_factory):
    return write_synthetic_dataset(tmp_path_factory.mktemp('ds') / 'synthetic', n_train=4,
                                     n_test=2, seconds=3.0)


def test_contact_end_indices_grid_and_phase():
    trial = synthetic_trial(seconds=3.0)
    end = contact_end_indices(trial, 512, 32)
    assert end.size > 0
    assert np.all((end - 511) % 32 == 0)
    assert np.all(trial.stamps_ns[end] >= trial.contact_ns[0])
    assert np.all(trial.stamps_ns[end] <= trial.contact_ns[1])
    # every grid point inside the contact phase is present
    grid = np.arange(511, trial.wrist.size, 32)
    inside = grid[(trial.stamps_ns[grid] >= trial.contact_ns[0])]
    np.testing.assert_array_equal(end, inside)


def test_window_set_features_and_labels_match_single_windows():
    trial = synthetic_trial(seconds=2.5)
    config = T.model_feature_config('cnn_ms')
    ws = window_set([trial], config, 50)
    k = len(ws) // 2
    i = int(ws.end[k])
    np.testing.assert_allclose(ws.x[k], features(trial.wrist[i - 511:i + 1], config),
                               rtol=1e-4, atol=1e-4)
    assert ws.y[k] == pytest.approx(trial.reference[i], abs=1e-5)   # label at the last sample


def test_spectral_models_use_reflect_padding_and_are_offset_invariant():
    config = T.model_feature_config('cnn_ms')
    assert config.pad_mode == 'reflect' and config.drop_low == 5
    x = synthetic_trial(seconds=1.0).wrist[-512:]
    np.testing.assert_allclose(features(x + 2.0, config), features(x, config), atol=1e-6)
    assert T.model_feature_config('cnn_ms', drop_low=2).drop_low == 2
    assert T.model_feature_config('cnn').representation == 'raw'


def test_fit_normalisation_per_channel_and_scalar():
    rng = np.random.default_rng(0)
    x = rng.normal(3.0, 2.0, (500, 17, 4)) * np.array([1, 2, 3, 4])
    n = T.fit_normalisation(x, np.full(500, 2.0), raw=False)
    assert len(n.input_mean) == 4
    np.testing.assert_allclose(n.input_std, x.reshape(-1, 4).std(axis=0))
    assert n.label_std == 1.0    # constant labels: no division by zero
    r = T.fit_normalisation(rng.normal(1.0, 0.5, (100, 256)), rng.normal(0, 1, 100), raw=True)
    assert len(r.input_mean) == 1 and r.input_mean[0] == pytest.approx(1.0, abs=0.05)


@pytest.mark.slow
def test_training_learns_and_is_deterministic():
    trials = [synthetic_trial(f't{i}', seconds=3.0, force_n=1 + i % 3, seed=i)
              for i in range(6)]
    config = T.model_feature_config('cnn_ms')
    ws = window_set(trials, config, 16)
    kw = dict(config=T.PAPER.replace(epochs=40, seed=3, batch_size=128), progress=lambda m: None)
    est_a, info_a = T.train_arrays('cnn_ms', config, ws.x, ws.y, **kw)
    est_b, info_b = T.train_arrays('cnn_ms', config, ws.x, ws.y, **kw)
    # numpy inference sees the trained weights, and it learned something
    assert info_a['train_rmse'] < 0.5 * float(np.std(ws.y))
    np.testing.assert_array_equal(est_a.predict_features(ws.x[:50]),
                                  est_b.predict_features(ws.x[:50]))
    est_c, _ = T.train_arrays('cnn_ms', config, ws.x, ws.y, config=kw['config'].replace(seed=4),
                              progress=lambda m: None)
    assert not np.allclose(est_a.predict_features(ws.x[:50]), est_c.predict_features(ws.x[:50]))


def test_train_on_dataset_metadata_cache_and_file(dataset, tmp_path):
    est, meta = T.train_on_dataset(dataset, 'fnn_ms', epochs=3, progress=lambda m: None)
    assert meta['manifest_sha256'] == manifest_hash(dataset)
    assert meta['epochs'] == 3 and meta['seed'] == 0 and meta['stride'] == 64
    assert meta['train_windows'] > 0 and np.isfinite(meta['train_rmse'])
    assert list((dataset / CACHE_DIRNAME).glob('windows-*.npz'))
    path = T.save_trained(est, meta, tmp_path / 'm.npz')
    loaded = load_model(path)
    assert loaded.meta['training']['manifest_sha256'] == meta['manifest_sha256']
    ws = cached_window_set(dataset, load_trials(dataset, 'train'), est.feature_config, 32)
    np.testing.assert_allclose(loaded.predict_features(ws.x[:20]),
                               est.predict_features(ws.x[:20]), rtol=1e-6, atol=1e-6)


def test_errors_name_the_bad_value(tmp_path, dataset):
    with pytest.raises(InputError, match='does not exist'):
        load_trials(tmp_path / 'nope')
    (tmp_path / 'empty').mkdir()
    (tmp_path / 'empty' / 'manifest.json').write_text(json.dumps({'trials': []}))
    with pytest.raises(InputError, match='empty manifest'):
        load_trials(tmp_path / 'empty')
    with pytest.raises(ConfigError, match="unknown model kind 'tdnn'"):
        T.train_on_dataset(dataset, 'tdnn', epochs=1)
    with pytest.raises(ConfigError, match='drop_low'):
        T.model_feature_config('cnn', drop_low=2)
    config = T.model_feature_config('cnn_ms')
    with pytest.raises(InputError, match='no contact-phase windows'):
        T.train_arrays('cnn_ms', config, np.empty((0,) + config.shape), np.empty(0))
    # a contact phase before the first full window leaves no windows
    late = json.loads((dataset / 'manifest.json').read_text())
    for e in late['trials']:
        e['metadata']['contact_phase_ns'] = [0, 100_000_000]
    bad = tmp_path / 'short'
    bad.mkdir()
    for split in ('train', 'test'):
        (bad / split).symlink_to(dataset / split)
    (bad / 'manifest.json').write_text(json.dumps(late))
    with pytest.raises(InputError, match='no contact-phase windows'):
        T.train_on_dataset(bad, 'cnn_ms', epochs=1, progress=lambda m: None, cache=False)


def test_cli_train_writes_model(dataset, tmp_path, capsys):
    from grinding_force_estimator.cli import main
    out = tmp_path / 'lpf.npz'
    assert main(['train', '--data', str(dataset), '--model', 'lpf', '--out', str(out)]) == 0
    assert load_model(out).kind == 'lpf'
    assert main(['train', '--data', str(tmp_path / 'x'), '--model', 'cnn', '--out',
                 str(tmp_path / 'y.pt')]) == 2
    assert 'does not exist' in capsys.readouterr().err
    assert not (tmp_path / 'y.pt').exists()


def test_air_windows_are_the_grid_before_the_contact_phase_with_reference_labels():
    trial = synthetic_trial(seconds=3.0)
    air = air_end_indices(trial, 512, 16)
    assert air.size == len(range(511, 1000, 16))       # ends 0.511 .. 0.999 s, contact at 1 s
    assert np.all(trial.stamps_ns[air] < trial.contact_ns[0])
    assert np.all((air - 511) % 16 == 0)
    config = T.model_feature_config('cnn_ms')
    plain = window_set([trial], config, 16)
    both = window_set([trial], config, 16, air=True)
    assert len(both) == len(plain) + air.size
    np.testing.assert_array_equal(np.sort(both.end), np.concatenate([air, plain.end]))
    np.testing.assert_allclose(both.y[:air.size], trial.reference[air])
    assert np.all(both.y[:air.size] == 0.0)          # in the air the reference reads 0 N
    with pytest.raises(InputError, match='stride must be >= 1, got 0'):
        air_end_indices(trial, 512, 0)


def test_train_with_air_windows_records_them_and_keeps_validation_on_contact(dataset):
    quiet = dict(epochs=2, cache=False, progress=lambda m: None)
    _, plain = T.train_on_dataset(dataset, 'cnn_ms', **quiet)
    est, air = T.train_on_dataset(dataset, 'cnn_ms', air_windows=True, **quiet)
    assert not plain['air_windows'] and plain['air_train_windows'] == 0
    assert air['air_windows'] and air['air_train_windows'] > 0
    assert air['train_windows'] == plain['train_windows'] + air['air_train_windows']
    assert air['val_windows'] == plain['val_windows']
    # the training facts (force range of the fused gate) stay those of the contact windows
    assert air['label_min_n'] == plain['label_min_n']
    assert air['air_data'] is None and air['air_data_windows'] == 0
    # an in-air recording dataset adds every one of its windows
    _, extra = T.train_on_dataset(dataset, 'cnn_ms', air_data=dataset, **quiet)
    assert extra['air_windows'] and extra['air_data_windows'] > 0
    assert extra['air_data_sha256'] == manifest_hash(dataset)
    assert extra['air_train_windows'] == air['air_train_windows'] + extra['air_data_windows']


@pytest.mark.parametrize('kind', ['cnn', 'lpf'])
def test_air_windows_are_refused_for_raw_force_models(dataset, kind):
    with pytest.raises(ConfigError, match=f"air_windows applies to the spectral models, not "
                                          f"'{kind}'"):
        T.train_on_dataset(dataset, kind, air_windows=True, epochs=1, cache=False,
                           progress=lambda m: None)


def test_cli_train_air_windows(dataset, tmp_path):
    from grinding_force_estimator.cli import main
    out = tmp_path / 'air.pt'
    assert main(['train', '--data', str(dataset), '--model', 'cnn_ms', '--epochs', '1',
                 '--air-windows', '--out', str(out)]) == 0
    assert load_model(out).meta['training']['air_windows'] is True


def test_load_trials_with_other_topics_tared_labels_and_the_rate_checked(tmp_path):
    """Trial bags under other topic names, without a reference: tared-sensor labels; a trial
    at another rate than the model's is refused naming it."""
    from grinding_force_estimator.io import bags
    ds = write_synthetic_dataset(tmp_path / 'ds', n_train=2, n_test=0, seconds=3.0)
    for name in ('train_000', 'train_001'):
        path = ds / 'train' / name
        data = bags.read_bag(path)
        wrist = data.series[topics.WRIST]
        if name == 'train_001':         # 500 Hz
            wrist = bags.WrenchSeries(wrist.stamps_ns[::2], wrist.values[::2], 'tool0')
        bags.write_bag(path, {'/netft_data': wrist}, metadata=data.metadata, overwrite=True)
    with pytest.raises(BagError, match="required topic '/ft_sensor/wrench' is missing"):
        load_trials(ds, labels='tared-sensor')
    with pytest.raises(BagError, match="required topic '/worktable/wrench' is missing"):
        load_trials(ds, wrench_topic='/netft_data')
    (t0,) = load_trials(ds, wrench_topic='/netft_data', labels='tared-sensor', limit=1)
    np.testing.assert_allclose(t0.reference, tared_sensor_label(t0.wrist))
    with pytest.raises(InputError, match=r"train_001'.*the stream is at 500\.0 Hz but the "
                                         r"model needs 1000 Hz"):
        load_trials(ds, wrench_topic='/netft_data', labels='tared-sensor',
                      sample_rate_hz=1000.0)


def test_validation_takes_a_tenth_of_every_z_group_at_least_one():
    from grinding_force_estimator.training.dataset import Trial, split_validation

    def trials(z, n):
        return [Trial(f'z{z}_{i}', 'train', None, None, None, (0, 1), {'z_command_mm': z})
                for i in range(n)]
    paper = trials(-1.0, 15) + trials(0.0, 15) + trials(2.0, 4)     # Data1-like, a small group
    tr, va = split_validation(paper)
    assert [t.name for t in va] == ['z-1.0_14', 'z0.0_14']          # groups under 5: none
    assert len(tr) == 32
    calib = trials(0.0, 80)                                        # force control: one z
    tr, va = split_validation(calib)
    assert [t.name for t in va] == [f'z0.0_{i}' for i in range(72, 80)] and len(tr) == 72
    assert len(split_validation(calib, per_group=1)[1]) == 1
