"""``gfe dataset``: recorded bags (written by other tools, other topic names, other traffic,
several contacts each, no manifest) -> the dataset train/evaluate read; refusals leave
nothing."""

import json
import shutil

import numpy as np
import pytest

import sim_signals
from grinding_force_estimator.training.dataset import (load_trials, manifest_labels,
                                                       tared_sensor_label)
from grinding_force_estimator.cli import main as gfe
from grinding_force_estimator.io import bags, topics

WRENCH, REF = '/netft_data', '/force_plate/wrench'
LEVELS = ((0.6, 4.0, 2.0), (3.0, 0.9, 6.0), (1.5, 5.0, 2.5))


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    """Three bags of three writers, 3 contacts each, reference on its own topic."""
    d = tmp_path_factory.mktemp('rec')
    out = []
    for k, (lv, writer) in enumerate(zip(LEVELS, ('rosbags-v8-mcap', 'rosbags-v9-sqlite3',
                                                  'mcap-ros2'))):
        t = sim_signals.profile_trial(lv, 900 + k, hold_s=2.0)
        out.append((sim_signals.write_foreign(d / f'session{k}', writer,
                                              (WRENCH, t['stamps'], t['wrist']),
                                              (REF, t['stamps'], t['reference'])), t))
    return out


def _no_leftovers(path):
    return not path.exists() and not any(p.name.startswith(f'.{path.name}')
                                         for p in path.parent.iterdir())


@pytest.mark.slow
def test_dataset_from_recorded_bags(recorded, tmp_path, capsys):
    out = tmp_path / 'ds'
    assert gfe(['dataset', *[str(p) for p, _ in recorded], '--out', str(out),
                '--wrench-topic', WRENCH, '--reference-topic', REF]) == 0
    captured = capsys.readouterr()
    out_text, err = captured.out, captured.err      # the result on stdout, progress on stderr
    assert f'gfe dataset: wrote {out}: 9 trials' in out_text and 'wrote' not in err, captured
    for p, _ in recorded:
        assert f'{p}: ' in out_text and '1000.0 Hz' in out_text and \
            '3 contacts, 3 trials' in out_text, out_text
        assert f'writing the 3 trials of {p}' in err and '3 contacts' not in err, err
        png = out / 'plots' / f'{p.name}.png'
        assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    manifest = json.loads((out / 'manifest.json').read_text())
    entries = manifest['trials']
    assert len(entries) == 9 and manifest['settings']['labels'] == 'reference'
    assert manifest['settings']['source_topics'] == {'wrench': WRENCH, 'reference': REF}
    # split by force level: every 5th of the sorted contacts (ranks 2 and 7) is a test trial
    by_level = sorted(entries, key=lambda e: e['metadata']['level_n'])
    assert [e['split'] for e in by_level] == ['train'] * 2 + ['test'] + ['train'] * 4 + \
        ['test'] + ['train']
    true = {p.name: t for p, t in recorded}
    for e in entries:
        m = e['metadata']
        t = true[e['name'].split('_c')[0]]
        c = t['contacts'][m['contact_index']]
        assert abs(m['contact_start_ns'] - c['start_ns']) < 50_000_000
        assert c['start_ns'] < m['contact_phase_ns'][0] < m['contact_phase_ns'][1] \
            < c['end_ns']
        # the trial bag: the package's topics, the source's samples of its span
        data = bags.read_bag(out / e['path'], require=(topics.WRIST, topics.REFERENCE))
        w = data.series[topics.WRIST]
        assert data.metadata['source_topics']['wrench'] == WRENCH
        a, b = np.searchsorted(t['stamps'], m['span_ns'])
        np.testing.assert_array_equal(w.values, t['wrist'][a:b + 1])
        assert w.frame_id == 'tool0'
    trials = load_trials(out, split='train')
    assert len(trials) == 7 and all(np.ptp(t.reference) > 0.5 for t in trials)


def test_tared_sensor_labels_need_no_reference(recorded, tmp_path, capsys):
    p, t = recorded[0]
    plain = tmp_path / 'plain'
    sim_signals.write_foreign(plain, 'rosbags-v9-mcap', (WRENCH, t['stamps'], t['wrist']),
                              traffic=False)
    out = tmp_path / 'ds'
    assert gfe(['dataset', str(plain), '--out', str(out), '--wrench-topic', WRENCH]) == 2
    err = capsys.readouterr().err
    assert "no reference topic '/worktable/wrench'" in err and '--labels tared-sensor' in err
    assert _no_leftovers(out)
    assert gfe(['dataset', str(plain), '--out', str(out), '--wrench-topic', WRENCH,
                '--labels', 'tared-sensor']) == 0
    assert manifest_labels(out) == 'tared-sensor'
    trials = load_trials(out)                      # the dataset's labels by default
    assert len(trials) == 3
    for tr in trials:
        np.testing.assert_allclose(tr.reference, tared_sensor_label(tr.wrist))
        assert topics.REFERENCE not in bags.read_bag(out / tr.split / tr.name).series
    with pytest.raises(Exception, match="required topic '/worktable/wrench' is missing"):
        load_trials(out, labels='reference')


def _decimated(t, k):
    return t['stamps'][::k], t['wrist'][::k]


BAD = {
    'rate_500': (lambda t: _decimated(t, 2), 'the stream is at 500.0 Hz but the model'),
    'rate_100': (lambda t: _decimated(t, 10), 'the stream is at 100.0 Hz but the model'),
    'saturated': (lambda t: (t['stamps'], _with(t['wrist'], (slice(3000, 3010), 2), 1500.0)),
                  'beyond saturation_n 1000 N: a saturated sensor'),
    'clipped': (lambda t: (t['stamps'], _with(t['wrist'], (slice(3000, 3100), 2), 9.5)),
                'stays at its extreme 9.500 N for 100 samples'),
    'nan': (lambda t: (t['stamps'], _with(t['wrist'], (4000, 1), np.nan)),
            'non-finite samples (NaN or Inf), the first at stamp'),
}


def _with(values, index, value):
    v = values.copy()
    v[index] = value
    return v


@pytest.mark.slow
@pytest.mark.parametrize('case', list(BAD) + ['no_contact', 'empty', 'missing_topic',
                                              'wrong_type', 'truncated'])
def test_refuses_what_cannot_serve(recorded, tmp_path, capsys, case):
    _, t = recorded[1]
    bag = tmp_path / 'bag'
    if case in BAD:
        stamps, values = BAD[case][0](t)
        message = BAD[case][1]
        bags.write_bag(bag, {WRENCH: bags.WrenchSeries(stamps, values, 'tool0')})
    elif case == 'no_contact':
        air = sim_signals.air_trial(6.0, seed=11)
        bags.write_bag(bag, {WRENCH: bags.WrenchSeries(air['stamps'], air['wrist'], 'tool0')})
        message = 'no contact found: the force never rose'
    elif case == 'empty':
        from rosbags.rosbag2 import Writer
        with Writer(bag, version=9) as w:
            w.add_connection(WRENCH, bags.WRENCH_TYPE, typestore=bags.typestore())
        message = 'the bag is empty'
    elif case == 'missing_topic':
        bags.write_bag(bag, {'/other': bags.WrenchSeries(t['stamps'], t['wrist'], 'x')})
        message = "required topic '/netft_data' is missing"
    elif case == 'wrong_type':
        sim_signals.write_foreign(bag, 'rosbags-v9-mcap', ('/ok', t['stamps'], t['wrist']))
        shutil.move(str(bag), str(tmp_path / 'tmp'))
        bag = tmp_path / 'bag'
        from rosbags.rosbag2 import Reader, Writer
        with Reader(tmp_path / 'tmp') as r, Writer(bag, version=9) as w:
            conn = w.add_connection(WRENCH, 'sensor_msgs/msg/JointState',
                                    typestore=bags.typestore())
            for c, ts, raw in r.messages([c for c in r.connections if c.topic ==
                                          '/joint_states']):
                w.write(conn, ts, raw)
        message = "topic '/netft_data' has type ['sensor_msgs/msg/JointState']"
    else:
        bags.write_bag(bag, {WRENCH: bags.WrenchSeries(t['stamps'], t['wrist'], 'tool0')})
        f = next(bag.glob('*.mcap'))
        f.write_bytes(f.read_bytes()[:f.stat().st_size // 2])
        message = 'cannot read the bag (truncated or corrupt'
    good = recorded[0][0]
    out = tmp_path / 'ds'
    code = gfe(['dataset', str(good), str(bag), '--out', str(out), '--wrench-topic', WRENCH,
                '--labels', 'tared-sensor'])
    err = capsys.readouterr().err
    assert code == 2 and 'gfe dataset: error:' in err and str(bag) in err and message in err, \
        err
    assert _no_leftovers(out), list(tmp_path.iterdir())


def test_a_gap_inside_a_contact_skips_it_and_is_reported(recorded, tmp_path, capsys):
    _, t = recorded[2]
    c = t['contacts'][1]
    cut = (t['stamps'] > c['start_ns'] + 600_000_000) & (t['stamps'] < c['start_ns'] +
                                                         800_000_000)
    bag = tmp_path / 'gappy'
    bags.write_bag(bag, {WRENCH: bags.WrenchSeries(t['stamps'][~cut], t['wrist'][~cut],
                                                   'tool0')})
    out = tmp_path / 'ds'
    assert gfe(['dataset', str(bag), '--out', str(out), '--wrench-topic', WRENCH,
                '--labels', 'tared-sensor']) == 0
    found = capsys.readouterr().out
    assert '1 gaps (longest 200 ms)' in found and 'contact 1:' in found and \
        'skipped: a 200 ms gap inside' in found, found
    names = [e['name'] for e in json.loads((out / 'manifest.json').read_text())['trials']]
    assert names == ['gappy_c00', 'gappy_c02']
    # an existing directory that is not a dataset is never replaced
    assert gfe(['dataset', str(bag), '--out', str(tmp_path), '--wrench-topic', WRENCH,
                '--labels', 'tared-sensor', '--overwrite']) == 2
    assert 'is not a dataset (no manifest.json)' in capsys.readouterr().err
