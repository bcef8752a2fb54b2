"""Reliability: bad bags through `gfe replay`, `gfe train` and `gfe evaluate`.

Each case: a clear message (``gfe <cmd>: error: ...`` naming the bag), exit code 2, and
nothing at the output path (outputs are written under a temporary name and renamed). NaN
samples have a documented behaviour instead (see docs/reliability.md): replay drops and counts
them like the node; train/evaluate refuse the trial, naming it.
"""

import math
import shutil

import numpy as np
import pytest

from grinding_force_estimator.training.synthetic import write_synthetic_dataset
from grinding_force_estimator.io import bags
from grinding_force_estimator.training.network import build_estimator
from grinding_force_estimator.cli import main as gfe
from grinding_force_estimator.io import topics
from grinding_force_estimator.estimator.model_file import save_model


@pytest.fixture(scope='module')
def dataset(tmp_path_factory):
    """1 train + 1 test synthetic trial, 2 s each (contact from 1 s)."""
    return write_synthetic_dataset(tmp_path_factory.mktemp('ds') / 'data', n_train=1,
                                     n_test=1, seconds=2.0)


@pytest.fixture(scope='module')
def model_file(tmp_path_factory):
    return save_model(tmp_path_factory.mktemp('m') / 'm.npz', build_estimator('cnn_ms', seed=0))


def _copy(dataset, tmp_path):
    d = tmp_path / 'data'
    shutil.copytree(dataset, d)
    return d


def _truncate(bag):
    f = next(bag.glob('*.mcap'))
    b = f.read_bytes()
    f.write_bytes(b[:len(b) // 2])


def _corrupt_header(bag):
    f = next(bag.glob('*.mcap'))
    b = bytearray(f.read_bytes())
    b[:64] = bytes(64)
    f.write_bytes(bytes(b))


def _corrupt_records(bag):
    """Garbage over the CDR encapsulation headers of some messages (not only the floats)."""
    f = next(bag.glob('*.mcap'))
    b = bytearray(f.read_bytes())
    i = b.find(b'\x00\x01\x00\x00', len(b) // 2)
    b[i:i + 4096] = b'\x5a' * 4096
    f.write_bytes(bytes(b))


def _drop_topic(bag, topic):
    data = bags.read_bag(bag, require=())
    series = {k: v for k, v in data.series.items() if k != topic}
    bags.write_bag(bag, series, metadata=data.metadata, overwrite=True)


def _wrong_type(bag, topic):
    """Rewrite ``bag`` with ``topic`` as std_msgs/String."""
    from rosbags.rosbag2 import Writer
    data = bags.read_bag(bag, require=())
    shutil.rmtree(bag)
    with Writer(bag, version=Writer.VERSION_LATEST) as w:
        for t, s in data.series.items():
            if t == topic:
                text, rihs = bags.msgdef(bags.STRING_TYPE)
                conn = w.add_connection(t, bags.STRING_TYPE, msgdef=text, rihs01=rihs)
                for ts in s.stamps_ns.tolist():
                    w.write(conn, ts, bags.encode_string('1.0'))
            else:
                text, rihs = bags.msgdef(bags.WRENCH_TYPE)
                conn = w.add_connection(t, bags.WRENCH_TYPE, msgdef=text, rihs01=rihs)
                for ts, row in zip(s.stamps_ns.tolist(), bags.encode_payloads(s)):
                    w.write(conn, ts, row.tobytes())


def _empty(bag):
    """A rosbag2 directory with the wrench connections but no message at all."""
    from rosbags.rosbag2 import Writer
    shutil.rmtree(bag)
    with Writer(bag, version=Writer.VERSION_LATEST) as w:
        text, rihs = bags.msgdef(bags.WRENCH_TYPE)
        for t in (topics.WRIST, topics.REFERENCE):
            w.add_connection(t, bags.WRENCH_TYPE, msgdef=text, rihs01=rihs)


def _nan(bag, topic, index, axis=2):
    data = bags.read_bag(bag, require=())
    s = data.series[topic]
    v = s.values.copy()
    v[index, axis] = math.nan
    series = dict(data.series)
    series[topic] = bags.WrenchSeries(s.stamps_ns, v, s.frame_id)
    bags.write_bag(bag, series, metadata=data.metadata, overwrite=True)


#: On the contact-phase window grid of both train (stride 32) and evaluate (stride 1).
ON_GRID = 511 + 32 * 20

BAD = {
    'truncated': (_truncate, 'truncated or corrupt'),
    'corrupt_header': (_corrupt_header, 'truncated or corrupt'),
    'corrupt_records': (_corrupt_records, 'is corrupt (size or CRC mismatch)'),
    'missing_wrist': (lambda b: _drop_topic(b, topics.WRIST),
                      "required topic '/ft_sensor/wrench' is missing"),
    'missing_reference': (lambda b: _drop_topic(b, topics.REFERENCE),
                          "required topic '/worktable/wrench' is missing"),
    'wrong_type': (lambda b: _wrong_type(b, topics.WRIST),
                   "'/ft_sensor/wrench' has type ['std_msgs/msg/String']"),
    'empty': (_empty, 'the bag is empty'),
}
#: missing_reference: replay needs only the wrist topic (it is a valid replay input).
REPLAY_CASES = [c for c in BAD if c != 'missing_reference']


def _no_output(path):
    left = [p.name for p in path.parent.iterdir() if p.name.startswith(('.' + path.name,
                                                                        path.name))]
    return not path.exists() and not left, left


@pytest.mark.parametrize('case', REPLAY_CASES)
@pytest.mark.parametrize('out_name', ['out_bag', 'out.mcap'])
def test_replay_refuses_bad_bag(dataset, model_file, tmp_path, capsys, case, out_name):
    d = _copy(dataset, tmp_path)
    bag = d / 'test' / 'test_000'
    mutate, message = BAD[case]
    mutate(bag)
    out = tmp_path / out_name
    code = gfe(['replay', str(bag), '--out', str(out), '--model', str(model_file)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert 'gfe replay: error:' in err and str(bag) in err and message in err, err
    ok, left = _no_output(out)
    assert ok, f'output left behind: {left}'


@pytest.mark.parametrize('case', list(BAD))
def test_train_refuses_bad_bag(dataset, tmp_path, capsys, case):
    d = _copy(dataset, tmp_path)
    bag = d / 'train' / 'train_000'
    mutate, message = BAD[case]
    mutate(bag)
    out = tmp_path / 'model.pt'
    code = gfe(['train', '--data', str(d), '--model', 'cnn_ms', '--out', str(out),
                '--epochs', '1', '--no-cache'])
    err = capsys.readouterr().err
    assert code == 2, err
    assert 'gfe train: error:' in err and str(bag) in err and message in err, err
    ok, left = _no_output(out)
    assert ok, f'output left behind: {left}'


@pytest.mark.parametrize('case', list(BAD))
def test_evaluate_refuses_bad_bag(dataset, model_file, tmp_path, capsys, case):
    d = _copy(dataset, tmp_path)
    bag = d / 'test' / 'test_000'
    mutate, message = BAD[case]
    mutate(bag)
    js = tmp_path / 'metrics.json'
    code = gfe(['evaluate', '--model', str(model_file), '--data', str(d), '--json', str(js)])
    captured = capsys.readouterr()
    assert code == 2, captured.err
    assert 'gfe evaluate: error:' in captured.err and str(bag) in captured.err \
        and message in captured.err, captured.err
    assert 'overall' not in captured.out
    ok, left = _no_output(js)
    assert ok, f'output left behind: {left}'


def test_bad_manifest_and_missing_trial_dir(dataset, model_file, tmp_path, capsys):
    d = _copy(dataset, tmp_path)
    shutil.rmtree(d / 'test' / 'test_000')
    js = tmp_path / 'metrics.json'
    assert gfe(['evaluate', '--model', str(model_file), '--data', str(d),
                '--json', str(js)]) == 2
    err = capsys.readouterr().err
    assert 'no such bag' in err and 'test_000' in err, err
    assert not js.exists()
    (d / 'manifest.json').write_text('{"trials": [')
    out = tmp_path / 'model.pt'
    assert gfe(['train', '--data', str(d), '--model', 'cnn_ms', '--out', str(out),
                '--epochs', '1']) == 2
    assert 'is not valid JSON' in capsys.readouterr().err
    assert not out.exists()


# ----- NaN samples: replay drops and counts; train/evaluate refuse the trial ------------------
def test_replay_drops_and_counts_nan_like_the_node(dataset, model_file, tmp_path, capsys):
    d = _copy(dataset, tmp_path)
    bag = d / 'test' / 'test_000'
    _nan(bag, topics.WRIST, 700)
    _nan(bag, topics.WRIST, 900, axis=4)           # an Inf-free NaN on a torque axis
    out = tmp_path / 'out.mcap'
    assert gfe(['replay', str(bag), '--out', str(out), '--model', str(model_file)]) == 0
    summary = capsys.readouterr().out               # the result on stdout
    data = bags.read_bag(out, require=(topics.WRIST, topics.FILTERED))
    wrist, filt = data.series[topics.WRIST], data.series[topics.FILTERED]
    assert wrist.non_finite_rows.tolist() == [700, 900]     # input kept as recorded
    assert len(filt) == len(wrist) - 2 and filt.non_finite_rows.size == 0
    assert not np.isin([wrist.stamps_ns[700], wrist.stamps_ns[900]], filt.stamps_ns).any()
    assert '2 samples without output (2 dropped: 2 non-finite' in summary, summary


#: How the NaN cases fail today (strict: a fix makes them XPASS -> drop the mark).
NAN_BUGS = {}
TOPICS = {'wrist': topics.WRIST, 'reference': topics.REFERENCE}


@pytest.mark.parametrize('command,which', [
    pytest.param(c, w, marks=pytest.mark.xfail(strict=True, reason=NAN_BUGS[(c, w)]))
    if (c, w) in NAN_BUGS else (c, w)
    for c in ('train', 'evaluate') for w in ('wrist', 'reference')])
def test_nan_sample_refuses_the_trial_naming_it(dataset, model_file, tmp_path, capsys,
                                                command, which):
    d = _copy(dataset, tmp_path)
    split = 'train' if command == 'train' else 'test'
    bag = d / split / f'{split}_000'
    _nan(bag, TOPICS[which], ON_GRID)
    out = tmp_path / ('model.pt' if command == 'train' else 'metrics.json')
    if command == 'train':
        argv = ['train', '--data', str(d), '--model', 'cnn_ms', '--out', str(out),
                '--epochs', '1', '--no-cache']
    else:
        argv = ['evaluate', '--model', str(model_file), '--data', str(d), '--json', str(out)]
    code = gfe(argv)
    captured = capsys.readouterr()
    assert code == 2, captured.err
    assert f'{split}_000' in captured.err and 'non-finite' in captured.err, captured.err
    assert not out.exists(), 'a result was written from a trial with a NaN sample'


@pytest.mark.parametrize('command', ['train', 'evaluate'])
@pytest.mark.parametrize('which', ['wrist', 'reference'])
def test_nan_sample_never_gives_a_result(dataset, model_file, tmp_path, capsys, command,
                                         which):
    """What holds today already, except for evaluate + NaN reference (see NAN_BUGS)."""
    d = _copy(dataset, tmp_path)
    split = 'train' if command == 'train' else 'test'
    _nan(d / split / f'{split}_000', TOPICS[which], ON_GRID)
    out = tmp_path / ('model.pt' if command == 'train' else 'metrics.json')
    argv = (['train', '--data', str(d), '--model', 'cnn_ms', '--out', str(out), '--epochs',
             '1', '--no-cache'] if command == 'train' else
            ['evaluate', '--model', str(model_file), '--data', str(d), '--json', str(out)])
    assert gfe(argv) == 2
    assert 'non-finite' in capsys.readouterr().err or which == 'reference'
    assert not out.exists()
