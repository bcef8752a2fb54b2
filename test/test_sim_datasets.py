"""gfe simulate datasets: layout, manifest, bag round trip (mcap, sqlite3), determinism,
caching, hysteresis summary, the CLI."""

import json

import numpy as np
import pytest

from grinding_force_estimator import bags
from grinding_force_estimator.cli import main
from grinding_force_estimator.errors import ConfigError, GfeError
from grinding_force_estimator.sim import datasets
from grinding_force_estimator.sim.scenarios import run_trial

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
    bag = bags.read_bag(out / entry['path'], require=(bags.TOPIC_WRIST, bags.TOPIC_REFERENCE))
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
    wrist = bag.series[bags.TOPIC_WRIST]
    np.testing.assert_array_equal(wrist.stamps_ns, r.stamps_ns)
    np.testing.assert_array_equal(wrist.values, r.wrist)
    np.testing.assert_array_equal(bag.series[bags.TOPIC_REFERENCE].values, r.reference)
    assert wrist.frame_id == 'ft_sensor'
    a, b = meta['contact_phase_ns']
    assert r.stamps_ns[0] < meta['contact_start_ns'] < a < b == r.stamps_ns[-1]


def test_same_seed_same_messages_and_cache(tmp_path):
    kw = dict(SMALL, z_commands_mm=(0.0,), progress=None)
    a = datasets.simulate_dataset('data1', tmp_path / 'a', jobs=2, **kw)
    b = datasets.simulate_dataset('data1', tmp_path / 'b', jobs=1, **kw)
    ma = json.loads((a / 'manifest.json').read_text())
    for t in ma['trials']:
        x, y = bags.read_bag(a / t['path']), bags.read_bag(b / t['path'])
        for topic in (bags.TOPIC_WRIST, bags.TOPIC_REFERENCE):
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
    assert np.max(bag.series[bags.TOPIC_WRIST].values[:, 2]) > 90.0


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
