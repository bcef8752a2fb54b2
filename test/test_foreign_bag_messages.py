"""Messages for other people's bags: what is wrong and what to do, never a guess.

Bags as other tools write them (rosbags' writer, rosbag2 metadata edited the way other
recorders leave it, directories without metadata.yaml), through ``open_bag`` and through
``gfe replay`` / ``gfe dataset`` / ``gfe evaluate``: every refusal names the bag (and the
topic), says which topics would serve and the option that picks them; a successful run prints
its result on stdout and its progress and warnings on stderr.
"""

import re
import shutil

import numpy as np
import pytest

import sim_signals
from grinding_force_estimator.cli import main as gfe
from grinding_force_estimator.errors import BagError
from grinding_force_estimator.estimator.model_file import save_model
from grinding_force_estimator.evaluation.replay import replay_offline, summary_text
from grinding_force_estimator.io import bags, topics
from grinding_force_estimator.training.network import build_estimator
from grinding_force_estimator.training.synthetic import write_synthetic_dataset

WRENCH, REF = '/netft_data', '/force_plate/wrench'
N = 2000


def _stamps(n=N, period_ns=1_000_000, t0=5_000_000_000):
    return t0 + np.arange(n, dtype=np.int64) * period_ns


def _values(n=N, seed=0):
    v = np.random.default_rng(seed).normal(0, 0.05, (n, 6))
    v[:, 2] += 3.0
    return v


def _foreign(path, writer='rosbags-v9-mcap', reference=False, traffic=False):
    st, v = _stamps(), _values()
    return sim_signals.write_foreign(path, writer, (WRENCH, st, v),
                                     (REF, st, _values(seed=1)) if reference else None,
                                     traffic=traffic)


@pytest.fixture(scope='module')
def model_file(tmp_path_factory):
    return save_model(tmp_path_factory.mktemp('m') / 'm.npz', build_estimator('cnn_ms', seed=0))


def _refused(path, match, **kw):
    with pytest.raises(BagError) as exc:
        bags.open_bag(path, **kw).close()
    text = str(exc.value)
    assert str(path) in text and re.search(match, text), text
    assert 'please report' not in text.lower(), text
    return text


# ----- metadata.yaml: each problem its own message, never "(truncated or corrupt?)" --------
def _edit_metadata(bag, pattern, repl):
    meta = bag / 'metadata.yaml'
    text, n = re.subn(pattern, repl, meta.read_text())
    assert n, pattern
    meta.write_text(text)


METADATA_CASES = {
    'serialization': (r'serialization_format: cdr', 'serialization_format: json',
                      r"unsupported serialization format 'json' \(topics \['/netft_data'\]\)"),
    'newer_version': (r'\bversion: 9', 'version: 10',
                      r'metadata version 10 not supported: this reader takes rosbag2 metadata '
                      r'versions 1-9'),
    'old_version': (r'\bversion: 9\n', 'version: 3\n',
                    None),                              # v3 and all keys: readable
    'old_version_lacking_keys': (r'  topics_with_message_count:(\n  [- ].*)*\n  version: 9',
                                 '  version: 3',
                                 r"metadata version 3 not supported: metadata.yaml lacks "
                                 r"\['topics_with_message_count'\]; recreate metadata.yaml "
                                 r'with `ros2 bag reindex'),
    'empty_plugin': (r'storage_identifier: \w+', "storage_identifier: ''",
                     r"storage plugin empty \(storage_identifier '' in metadata.yaml\).*the "
                     r'files .* are (mcap|sqlite3): set "storage_identifier: (mcap|sqlite3)"'),
    'unknown_plugin': (r'storage_identifier: \w+', 'storage_identifier: lmdb',
                       r"storage plugin 'lmdb' unknown"),
}


@pytest.mark.parametrize('writer', ['rosbags-v9-mcap', 'rosbags-v9-sqlite3'])
@pytest.mark.parametrize('case', list(METADATA_CASES))
def test_metadata_problems_get_their_own_message(tmp_path, writer, case):
    bag = _foreign(tmp_path / 'rec', writer)
    pattern, repl, match = METADATA_CASES[case]
    _edit_metadata(bag, pattern, repl)
    if match is None:
        with bags.open_bag(bag, require=(WRENCH,)) as r:
            assert r.counts[WRENCH] == N
        return
    text = _refused(bag, match)
    assert 'truncated or corrupt' not in text, text


def test_a_storage_error_never_passes_on_please_report(tmp_path, monkeypatch):
    """Whatever rosbags says, its "please report issue" is not for our users."""
    from rosbags.rosbag2 import Reader, ReaderError
    bag = _foreign(tmp_path / 'rec', 'rosbags-v9-sqlite3')

    def fail(self):
        raise ReaderError('Frobnication 7 not supported; please report issue.')
    monkeypatch.setattr(Reader, 'open', fail)
    _refused(bag, r'cannot read the bag \(truncated or corrupt\?\): ReaderError: '
                  r'Frobnication 7 not supported$')


# ----- directories without metadata.yaml --------------------------------------------------
def _strip_metadata(bag):
    (bag / 'metadata.yaml').unlink()
    return bag


@pytest.mark.parametrize('writer', ['rosbags-v9-mcap', 'rosbags-v9-sqlite3'])
def test_a_directory_with_one_storage_file_and_no_metadata_is_read(tmp_path, writer):
    bag = _strip_metadata(_foreign(tmp_path / 'rec', writer, traffic=True))
    data = bags.read_bag(bag, require=(WRENCH,))
    np.testing.assert_array_equal(data.series[WRENCH].values, _values())
    np.testing.assert_array_equal(data.series[WRENCH].stamps_ns, _stamps())


def _split(tmp_path, overlap_s=None):
    """Two .mcap files of one recording (the second after the first, or overlapping it)."""
    d = tmp_path / 'split'
    d.mkdir()
    st, v = _stamps(), _values()
    half = N // 2
    second = st[half:] if overlap_s is None else st[half:] - int(overlap_s * 1e9)
    bags.write_bare_mcap(d / 'split_1.mcap', {WRENCH: bags.WrenchSeries(second, v[half:],
                                                                         'tool0')})
    bags.write_bare_mcap(d / 'split_0.mcap', {WRENCH: bags.WrenchSeries(st[:half], v[:half],
                                                                         'tool0')})
    return d


def test_several_mcap_files_without_metadata_are_one_split_bag(tmp_path):
    d = _split(tmp_path)
    for max_messages in (bags.CHUNK_MESSAGES, 300):
        with bags.open_bag(d, require=(WRENCH,)) as r:
            got = [c[WRENCH].wrenches() for c in r.chunks([WRENCH], max_messages)]
        np.testing.assert_array_equal(np.concatenate([g.stamps_ns for g in got]), _stamps())
        np.testing.assert_array_equal(np.concatenate([g.values for g in got]), _values())


def test_overlapping_mcap_files_without_metadata_are_refused(tmp_path):
    d = _split(tmp_path, overlap_s=0.25)
    _refused(d, r'no metadata.yaml and 2 \.mcap files read as the parts of one split bag, but '
                r'split_0\.mcap and split_1\.mcap overlap in time \(0\.249 s\): separate '
                r'recordings, not one bag; pass each \.mcap file as a bag of its own')


def test_several_db3_or_mixed_files_without_metadata_say_what_to_do(tmp_path):
    a = _strip_metadata(_foreign(tmp_path / 'a', 'rosbags-v9-sqlite3'))
    b = _strip_metadata(_foreign(tmp_path / 'b', 'rosbags-v9-sqlite3'))
    shutil.copy(next(b.glob('*.db3')), a / 'a_1.db3')
    _refused(a, r"no metadata.yaml, and 2 \.db3 files \['a\.db3', 'a_1\.db3'\]: the parts of a "
                r'split sqlite3 bag are read together only through metadata.yaml; recreate '
                r'metadata.yaml with `ros2 bag reindex .* -s sqlite3` \(ROS 2 Humble or later\), '
                r'or pass one \.db3 file')
    (a / 'a_1.db3').unlink()
    bags.write_bare_mcap(a / 'x.mcap', {WRENCH: bags.WrenchSeries(_stamps(), _values(), 'x')})
    _refused(a, r"no metadata.yaml, and both \.mcap and \.db3 files \['x\.mcap', 'a\.db3'\]")
    for f in list(a.iterdir()):
        f.unlink()
    _refused(a, r'not a rosbag2 directory \(no metadata.yaml, no \.mcap or \.db3 file\)')


# ----- a missing topic: which topics are WrenchStamped, and the option ----------------------
def test_a_missing_topic_points_at_the_wrenchstamped_ones(tmp_path):
    one = _foreign(tmp_path / 'one', traffic=True)
    _refused(one, r"required topic '/ft_sensor/wrench' is missing; the bag has \['/diagnostics', "
                  r"'/joint_states', '/netft_data', '/tf'\]; its only "
                  r"geometry_msgs/msg/WrenchStamped topic is '/netft_data': pass "
                  r'--wrench-topic /netft_data$',
             require=(topics.WRIST,), options={topics.WRIST: '--wrench-topic'})
    two = _foreign(tmp_path / 'two', reference=True)
    _refused(two, r"its geometry_msgs/msg/WrenchStamped topics are \['/force_plate/wrench', "
                  r"'/netft_data'\]: pass --wrench-topic with one of them$",
             require=(topics.WRIST,), options={topics.WRIST: '--wrench-topic'})
    # the topic already in use is not offered for the other one
    _refused(two, r"required topic '/worktable/wrench' is missing; .*its only "
                  r"geometry_msgs/msg/WrenchStamped topic is '/force_plate/wrench': pass "
                  r'--reference-topic /force_plate/wrench$',
             require=(WRENCH, topics.REFERENCE), options={topics.REFERENCE: '--reference-topic'})
    _refused(one, r"required topic '/x' is missing; .*; no other is a "
                  r'geometry_msgs/msg/WrenchStamped$', require=(WRENCH, '/x'))


def test_gfe_commands_suggest_the_topic_option(tmp_path, model_file, capsys):
    bag = _foreign(tmp_path / 'rec', reference=True, traffic=True)
    out = tmp_path / 'out'
    assert gfe(['replay', str(bag), '--out', str(out), '--model', str(model_file)]) == 2
    err = capsys.readouterr().err
    assert f"gfe replay: error: {bag}: required topic '/ft_sensor/wrench' is missing" in err \
        and 'pass --wrench-topic with one of them' in err, err
    assert gfe(['dataset', str(bag), '--out', str(out), '--wrench-topic', WRENCH,
                '--reference-topic', '/worktable/wrench', '--model', str(model_file)]) == 2
    err = capsys.readouterr().err
    assert f"{bag}: no reference topic '/worktable/wrench'; the bag has" in err and \
        "its only geometry_msgs/msg/WrenchStamped topic is '/force_plate/wrench': pass " \
        '--reference-topic /force_plate/wrench; or pass --labels tared-sensor' in err, err
    assert not out.exists()


# ----- rate refusals name the bag and the topic ---------------------------------------------
@pytest.fixture(scope='module')
def dataset(tmp_path_factory):
    return write_synthetic_dataset(tmp_path_factory.mktemp('ds') / 'data', n_train=1,
                                   n_test=1, seconds=2.0)


def test_every_rate_refusal_names_the_bag_and_the_topic(dataset, model_file, tmp_path, capsys):
    d = tmp_path / 'data'
    shutil.copytree(dataset, d)
    trial = d / 'test' / 'test_000'
    data = bags.read_bag(trial, require=())
    bags.write_bag(trial, {t: bags.WrenchSeries(s.stamps_ns[::2], s.values[::2], s.frame_id)
                           for t, s in data.series.items()}, metadata=data.metadata,
                   overwrite=True)
    want = f'topic {topics.WRIST}: the stream is at 500.0 Hz but the model'
    assert gfe(['evaluate', '--model', str(model_file), '--data', str(d)]) == 2
    err = capsys.readouterr().err
    assert f"gfe evaluate: error: trial bag '{trial}' {want}" in err, err
    assert gfe(['dataset', str(trial), '--out', str(tmp_path / 'ds'), '--labels',
                'tared-sensor', '--model', str(model_file)]) == 2
    err = capsys.readouterr().err
    assert f'gfe dataset: error: {trial} {want}' in err, err
    assert gfe(['replay', str(trial), '--out', str(tmp_path / 'o'), '--model',
                str(model_file)]) == 2
    err = capsys.readouterr().err
    assert f'gfe replay: error: {trial} {want}' in err, err


def test_evaluate_prints_its_result_on_stdout(dataset, model_file, capsys):
    assert gfe(['evaluate', '--model', str(model_file), '--data', str(dataset)]) == 0
    captured = capsys.readouterr()
    assert 'overall' in captured.out and 'test_000' in captured.out, captured
    assert 'overall' not in captured.err and 'RMSE' not in captured.err, captured


# ----- replay with a reference: say what was scored ----------------------------------------
def test_replay_says_the_rmse_is_the_fallbacks_when_no_output_is_the_models(tmp_path,
                                                                            model_file,
                                                                            capsys):
    st = _stamps(period_ns=10_000_000)                      # 100 Hz for a 1 kHz model
    bag = bags.write_bag(tmp_path / 'slow', {
        WRENCH: bags.WrenchSeries(st, _values(), 'tool0'),
        REF: bags.WrenchSeries(st, _values(seed=1), 'plate')})
    out = tmp_path / 'out'
    assert gfe(['replay', str(bag), '--out', str(out), '--model', str(model_file),
                '--wrench-topic', WRENCH, '--reference-topic', REF, '--allow-rate-mismatch',
                '--workers', '1']) == 0
    captured = capsys.readouterr()
    text = captured.out
    assert re.search(f"against the reference {REF}: no output was the model's estimate: all "
                     rf"{N} were the low-pass fallback \(warming_up \d+, rate_mismatch \d+\); "
                     "the RMSE below is the fallback's", text), text
    assert re.search(rf'RMSE \d+\.\d{{4}} N over those {N} outputs', text), text
    assert f'over all {N} outputs' not in text, text
    assert "WARNING: none of the" in captured.err and 'WARNING' not in text, captured


def test_replay_scores_the_models_estimates_apart_from_the_fallback(tmp_path):
    t = sim_signals.profile_trial((0.7, 3.5), 431, hold_s=2.0)
    bag = sim_signals.write_foreign(tmp_path / 'rec', 'rosbags-v9-mcap',
                                    (WRENCH, t['stamps'], t['wrist']),
                                    (REF, t['stamps'], t['reference']), traffic=False)
    s = replay_offline(bag, tmp_path / 'out', wrench_topic=WRENCH, reference_topic=REF,
                       workers=1)
    ref = s['reference']
    filt = bags.read_bag(tmp_path / 'out', require=()).series[topics.FILTERED]
    e = filt.values[:, 2] - t['reference'][:, 2]
    assert 0 < ref['n_estimates'] == s['estimates'] and ref['n_others'] == \
        s['fallback'] + s['invalid_estimates'] > 0
    assert ref['n_estimates'] + ref['n_others'] == ref['n_outputs'] == e.size
    assert ref['rmse_estimates'] ** 2 * ref['n_estimates'] + ref['rmse_others'] ** 2 * \
        ref['n_others'] == pytest.approx(np.sum(e ** 2), rel=1e-9)
    text = summary_text(s)
    assert f"RMSE {ref['rmse_estimates']:.4f} N over the model's {s['estimates']} valid " \
           'estimates' in text, text
    assert f"RMSE {ref['rmse_others']:.4f} N over the {ref['n_others']} other outputs " \
           '(low-pass fallback: warming_up ' in text, text
    assert f"RMSE {ref['rmse_outputs']:.4f} N over all {e.size} outputs" in text, text
