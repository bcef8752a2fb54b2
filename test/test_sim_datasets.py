"""gfe simulate datasets: layout, manifest, bag round trip (mcap, sqlite3), determinism,
caching, hysteresis summary, the CLI."""

import json

import numpy as np
import pytest

from grinding_force_estimator.io import bags
from grinding_force_estimator.cli import main
from grinding_force_estimator.errors import ConfigError, GfeError
from grinding_force_estimator.sim import datasets
from grinding_force_estimator.sim.scenarios import run_trial
from grinding_force_estimator.io import topics

SMALL = dict(train_per_command=1, test_per_command=1, duration_s=2.5,
             z_commands_mm=(-1.0, 1.0))


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_dataset_layout_and_bag_round_trip(tmp_path, storage):
    out = datasets.simulate_dataset('data2', tmp_path / 'd2', storage=storage, progress=None,
                                    **SMALL)
    man = json.loads((out / 'manifest.json').read_text())
    assert man['settings']['offset_n'] == 2.0 and man['settings']['storage'] == storage
    assert [t['split'] for t in man['trials']] == ['train', 'test', 'train', 'test']
    entry = man['trials'][1]
    assert entry['path'].startswith('test/')
    bag = bags.read_bag(out / entry['path'], require=(topics.WRIST, topics.REFERENCE))
    meta = bag.metadata
    assert meta == entry['metadata']
    for key in ('dataset', 'split', 'trial_index', 'z_command_mm', 'force_command_n', 'seed',
                'offset_n', 'drift_rate_n_per_s', 'xy_m', 'duration_s', 'contact_start_ns',
                'contact_phase_ns', 'grinder'):
        assert key in meta, key
    assert 0.42 <= meta['grinder']['mu'] <= 0.50
    # the bag holds exactly what run_trial produces for that trial
    plan = {name: spec for name, _, spec in datasets.trial_plan(man['settings'])}
    r = run_trial(plan[entry['name']])
    wrist = bag.series[topics.WRIST]
    np.testing.assert_array_equal(wrist.stamps_ns, r.stamps_ns)
    np.testing.assert_array_equal(wrist.values, r.wrist)
    np.testing.assert_array_equal(bag.series[topics.REFERENCE].values, r.reference)
    assert wrist.frame_id == 'ft_sensor'
    a, b = meta['contact_phase_ns']
    assert r.stamps_ns[0] < meta['contact_start_ns'] < a < b == r.stamps_ns[-1]


@pytest.mark.slow
def test_same_seed_same_messages_and_cache(tmp_path):
    kw = dict(SMALL, z_commands_mm=(0.0,), progress=None)
    a = datasets.simulate_dataset('data1', tmp_path / 'a', jobs=2, **kw)
    b = datasets.simulate_dataset('data1', tmp_path / 'b', jobs=1, **kw)
    ma = json.loads((a / 'manifest.json').read_text())
    for t in ma['trials']:
        x, y = bags.read_bag(a / t['path']), bags.read_bag(b / t['path'])
        for topic in (topics.WRIST, topics.REFERENCE):
            np.testing.assert_array_equal(x.series[topic].values, y.series[topic].values)
        assert x.metadata == y.metadata
    stamp = (a / 'manifest.json').stat().st_mtime_ns
    assert not datasets.is_cached(a, datasets.resolve_settings('data1', **SMALL))  # other z
    assert datasets.is_cached(a, datasets.resolve_settings('data1', **dict(SMALL,
                                                                          z_commands_mm=(0,))))
    datasets.simulate_dataset('data1', a, **kw)         # same settings: reused
    assert (a / 'manifest.json').stat().st_mtime_ns == stamp
    c = datasets.simulate_dataset('data1', tmp_path / 'c', seed=1, **kw)
    mc = json.loads((c / 'manifest.json').read_text())
    assert mc['trials'][0]['metadata']['seed'] != ma['trials'][0]['metadata']['seed']


def test_hysteresis_dataset(tmp_path):
    out = datasets.simulate_dataset('hysteresis', tmp_path / 'h', train_per_command=1,
                                    test_per_command=0, randomise=False, progress=None)
    h = json.loads((out / 'hysteresis.json').read_text())
    assert h['pushes'] == 9 and len(h['residuals_n']) == 1
    assert h['mean_n'] == pytest.approx(4.31, abs=0.3)
    assert h['paper'] == {'mean_n': 4.31, 'variance_n2': 1.54}
    man = json.loads((out / 'manifest.json').read_text())
    bag = bags.read_bag(out / man['trials'][0]['path'])
    assert np.max(bag.series[topics.WRIST].values[:, 2]) > 90.0


def test_settings_validation(tmp_path):
    with pytest.raises(ConfigError, match="dataset='data9'"):
        datasets.resolve_settings('data9')
    with pytest.raises(ConfigError, match=r'z command \+3 mm'):
        datasets.resolve_settings('data1', z_commands_mm=(3.0,))
    with pytest.raises(ConfigError, match='unknown dataset setting'):
        datasets.resolve_settings('data1', frobnicate=1)
    with pytest.raises(ConfigError, match="storage='zip'"):
        datasets.resolve_settings('data1', storage='zip')
    other = tmp_path / 'other'
    other.mkdir()
    (other / 'x.txt').write_text('keep me')
    with pytest.raises(GfeError, match='not a gfe dataset directory'):
        datasets.simulate_dataset('data1', other, progress=None, **SMALL)
    assert (other / 'x.txt').read_text() == 'keep me'


def test_cli_simulate(tmp_path, capsys):
    out = tmp_path / 'd4'
    rc = main(['simulate', '--dataset', 'data4', '--out', str(out), '--trials-per-command',
               '1:0', '--z-commands=0', '--duration', '2.5', '--storage', 'sqlite3'])
    assert rc == 0
    cap = capsys.readouterr()
    assert 'wrote' in cap.out and str(out) in cap.out
    assert '1/1 trials' in cap.err
    man = json.loads((out / 'manifest.json').read_text())
    assert man['settings']['xy_m'] == [0.02, -0.03]
    assert main(['simulate', '--dataset', 'data1', '--out', str(tmp_path / 'x'),
                 '--z-commands=5']) == 2


CONT = dict(train_trials=2, levels_per_contact=2, hold_s=1.2, contacts_per_trial=2,
            air_s=0.5, test_levels_n=(1.0, 4.0), test_per_level=1, test_duration_s=2.5,
            force_bands_n=((1.0, 2.0), (4.0, 4.5)))


def test_continuous_levels_cover_the_bands_evenly():
    s = datasets.resolve_settings('continuous', train_trials=30, levels_per_contact=3,
                                  force_bands_n=((0.5, 1.0), (3.0, 3.0), (5.0, 6.5)))
    lv = np.asarray(datasets.continuous_levels(s)).ravel()
    assert lv.size == 90
    inside = [((lv >= lo) & (lv <= hi)).sum() for lo, hi in s['force_bands_n']]
    assert inside == [30, 30, 30]                   # balanced, never outside a band
    assert np.unique(lv[lv > 4]).size == 30         # continuous within a band
    assert datasets.continuous_levels(s) == datasets.continuous_levels(
        datasets.resolve_settings('continuous', train_trials=30, levels_per_contact=3,
                                  force_bands_n=((0.5, 1.0), (3.0, 3.0), (5.0, 6.5))))
    other = datasets.continuous_levels(dict(s, seed=1))
    assert other != datasets.continuous_levels(s)


@pytest.mark.slow
def test_continuous_dataset(tmp_path):
    out = datasets.simulate_dataset('continuous', tmp_path / 'c', progress=None, **CONT)
    man = json.loads((out / 'manifest.json').read_text())
    assert [t['split'] for t in man['trials']] == ['train', 'train', 'test', 'test']
    levels = datasets.continuous_levels(man['settings'])
    for entry, trial_levels in zip(man['trials'][:2], levels):
        meta = entry['metadata']
        assert meta['kind'] == 'profile' and len(meta['contacts']) == 2
        bag = bags.read_bag(out / entry['path'])
        ref = bag.series[topics.REFERENCE]
        for c, contact_levels in zip(meta['contacts'], trial_levels):
            assert [k[1] for k in c['profile']] == [v for v in contact_levels for _ in (0, 1)]
            # each level held: the reference at its end is the level (5 % + 0.05 N)
            for j, level in enumerate(contact_levels):
                t_end = c['detected_ns'] + int(c['profile'][2 * j + 1][0] * 1e9)
                m = (ref.stamps_ns > t_end - 300_000_000) & (ref.stamps_ns <= t_end)
                assert ref.values[m, 2].mean() == pytest.approx(level, rel=0.05, abs=0.05)
        a, b = meta['contact_phase_ns']
        assert a == meta['contacts'][0]['phase_ns'][0] and b == meta['contacts'][1]['retract_ns']
    tests = man['trials'][2:]
    assert [t['metadata']['force_command_n'] for t in tests] == [1.0, 4.0]
    assert all(t['metadata']['kind'] == 'hold' and t['metadata']['z_command_mm'] == 0.0
               for t in tests)
    assert tests[0]['name'] == 'continuous_f1N_000'
    assert datasets.is_cached(out, datasets.resolve_settings('continuous', **CONT))


def test_continuous_settings_validation_and_paper_settings_unchanged():
    with pytest.raises(ConfigError, match=r"unknown continuous-dataset setting\(s\) "
                                          r"\['z_commands_mm'\]"):
        datasets.resolve_settings('continuous', z_commands_mm=(0.0,))
    with pytest.raises(ConfigError, match=r'force band \(0.1, 2\) N'):
        datasets.resolve_settings('continuous', force_bands_n=((0.1, 2.0),))
    with pytest.raises(ConfigError, match=r'force band \(3, 2\) N'):
        datasets.resolve_settings('continuous', force_bands_n=((3.0, 2.0),))
    with pytest.raises(ConfigError, match='force_bands_n is empty'):
        datasets.resolve_settings('continuous', force_bands_n=())
    with pytest.raises(ConfigError, match='expected distinct'):
        datasets.resolve_settings('continuous', test_levels_n=(1.0, 1.0))
    with pytest.raises(ConfigError, match='levels_per_contact=0'):
        datasets.resolve_settings('continuous', levels_per_contact=0)
    with pytest.raises(ConfigError, match='hold_s=0'):
        datasets.resolve_settings('continuous', hold_s=0)
    with pytest.raises(ConfigError, match='unknown dataset setting'):
        datasets.resolve_settings('data1', force_bands_n=((1.0, 2.0),))
    # the paper's datasets keep exactly their settings keys (manifests unchanged)
    assert set(datasets.resolve_settings('data1')) == set(datasets.DEFAULTS) | {'dataset',
                                                                                 'format'}


@pytest.mark.parametrize('name', ['data1', 'continuous'])
def test_mu_range_is_resolved_and_checked_alike_for_every_dataset(name):
    from grinding_force_estimator.sim.physics import SESSION_MU_RANGE
    assert datasets.resolve_settings(name)['mu_range'] == [float(v) for v in SESSION_MU_RANGE]
    assert datasets.resolve_settings(name, mu_range=(0.3, 0.35))['mu_range'] == [0.3, 0.35]
    with pytest.raises(ConfigError, match=r'mu_range=\(0.5, 0.4\): expected \(low, high\)'):
        datasets.resolve_settings(name, mu_range=(0.5, 0.4))
    with pytest.raises(ConfigError, match="mu_range='ab': expected two numbers"):
        datasets.resolve_settings(name, mu_range='ab')


def test_cli_simulate_continuous_is_the_calibration_recording(tmp_path, capsys):
    out = tmp_path / 'calib'
    assert main(['simulate', '--dataset', 'continuous', '--out', str(out), '--train-trials',
                 '1', '--test-per-level', '0']) == 0
    man = json.loads((out / 'manifest.json').read_text())
    for key, value in datasets.CALIBRATION_SETTINGS.items():
        if key not in ('train_trials', 'test_per_level'):
            got = man['settings'][key]
            assert got == ([list(v) for v in value] if key == 'force_bands_n' else value), key
    assert [t['split'] for t in man['trials']] == ['train']
    lo, hi = datasets.CALIBRATION_SETTINGS['force_bands_n'][0]
    (contact,) = man['trials'][0]['metadata']['contacts']     # one contact, one held level
    assert [f for _, f in contact['profile']] == [contact['profile'][0][1]] * 2
    assert lo <= contact['profile'][0][1] <= hi
    capsys.readouterr()
    assert main(['simulate', '--dataset', 'data1', '--out', str(tmp_path / 'x'),
                 '--train-trials', '3']) == 2
    assert "--train-trials and --test-per-level apply to --dataset continuous, not 'data1'" \
        in capsys.readouterr().err
