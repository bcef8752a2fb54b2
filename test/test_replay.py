"""Bag replay: offline `gfe replay` == the running force_estimator node over DDS."""

import numpy as np
import pytest

from grinding_force_estimator.cli import main as gfe
from grinding_force_estimator.estimator.filters import LowPassFilter
from grinding_force_estimator.io import bags
from grinding_force_estimator.estimator.model_file import load_model, shipped_model_path
from grinding_force_estimator.training.network import build_estimator
from grinding_force_estimator.evaluation.replay import estimate_series

from conftest_ros import Collector, RosSession, node_log, start_node, stop_process

N = 3000      # 3 s at 1 kHz


def _series(seed=0, t0_ns=10_000_000_000):
    rng = np.random.default_rng(seed)
    t = np.arange(N)
    stamps = t0_ns + t.astype(np.int64) * 1_000_000
    v = rng.normal(0, 0.02, (N, 6))
    v[:, 2] += 15 + 8 * np.sin(2 * np.pi * 0.4 * t / 1000) \
        + 1.5 * np.sin(2 * np.pi * 170 * t / 1000)        # contact force + spindle vibration
    ref = v.copy()
    ref[:, 2] = 15 + 8 * np.sin(2 * np.pi * 0.4 * t / 1000)
    return {topics.WRIST: bags.WrenchSeries(stamps, v, 'ft_sensor'),
            topics.REFERENCE: bags.WrenchSeries(stamps, ref, 'worktable')}


@pytest.fixture(scope='module')
def model_file(tmp_path_factory):
    path = tmp_path_factory.mktemp('model') / 'm.npz'
    save_model(path, build_estimator('cnn_ms', seed=0))
    return path


@pytest.fixture(scope='module')
def estimator(model_file):
    return load_model(model_file)


def test_offline_replay_writes_filtered_topic(tmp_path, model_file, estimator):
    bag = bags.write_bag(tmp_path / 'in', _series(), metadata={'trial': 't1'})
    out = tmp_path / 'out'
    assert gfe(['replay', str(bag), '--out', str(out), '--model', str(model_file),
                '--storage', 'sqlite3', '--invalid-output', 'estimate']) == 0
    data = bags.read_bag(out, require=(topics.WRIST, topics.FILTERED))
    assert data.storage == 'sqlite3' and data.metadata == {'trial': 't1'}
    assert set(data.series) == {topics.WRIST, topics.REFERENCE, topics.FILTERED}
    filt, wrist = data.series[topics.FILTERED], data.series[topics.WRIST]
    np.testing.assert_array_equal(filt.stamps_ns, wrist.stamps_ns)
    assert filt.frame_id == 'ft_sensor'
    fz = wrist.values[:, 2]
    w = estimator.warmup_samples
    np.testing.assert_allclose(filt.values[w:, 2], estimator.estimate_signal(fz), atol=1e-12)
    warm = LowPassFilter(5.0, 1000.0).filter(fz[:w])
    np.testing.assert_allclose(filt.values[:w, 2], warm, atol=1e-12)
    # the other five axes low-passed (passthrough's default, as LowPassFilterWrench does)
    for axis in (0, 1, 3, 4, 5):
        np.testing.assert_allclose(filt.values[:, axis],
                                   LowPassFilter(5.0, 1000.0).filter(wrist.values[:, axis]),
                                   rtol=0, atol=1e-12)


def test_offline_replay_errors_leave_no_output(tmp_path, model_file, capsys):
    out = tmp_path / 'out'
    assert gfe(['replay', str(tmp_path / 'missing'), '--out', str(out),
                '--model', str(model_file)]) == 2
    assert 'no such bag' in capsys.readouterr().err and not out.exists()
    bag = bags.write_bag(tmp_path / 'in', _series())
    bad_model = tmp_path / 'bad.pt'
    bad_model.write_bytes(b'not a model')
    assert gfe(['replay', str(bag), '--out', str(out), '--model', str(bad_model)]) == 2
    assert 'cannot load model file' in capsys.readouterr().err and not out.exists()
    assert list(tmp_path.iterdir()) != [] and not any(
        p.name.startswith('.out') for p in tmp_path.iterdir())
    only_ref = bags.write_bag(tmp_path / 'ref', {topics.REFERENCE:
                                                  _series()[topics.REFERENCE]})
    assert gfe(['replay', str(only_ref), '--out', str(out), '--model', str(model_file)]) == 2
    assert "required topic '/ft_sensor/wrench' is missing" in capsys.readouterr().err
    assert not out.exists()


def test_bare_mcap_from_mcap_ros2_writer_is_replayed(tmp_path, model_file, estimator):
    """A bare .mcap as the mcap tools write it (mcap-ros2-support's Writer, no metadata.yaml)."""
    from mcap_ros2.writer import Writer
    s = _series()[topics.WRIST]
    path = tmp_path / 'foreign.mcap'
    with open(path, 'wb') as f:
        writer = Writer(f)
        schema = writer.register_msgdef('geometry_msgs/msg/WrenchStamped', bags.msgdef(
            'geometry_msgs/msg/WrenchStamped')[0])
        for stamp, v in zip(s.stamps_ns.tolist(), s.values.tolist()):
            sec, nsec = divmod(stamp, 1_000_000_000)
            writer.write_message('/ft_sensor/wrench', schema, {
                'header': {'stamp': {'sec': sec, 'nanosec': nsec}, 'frame_id': 'ft_sensor'},
                'wrench': {'force': {'x': v[0], 'y': v[1], 'z': v[2]},
                           'torque': {'x': v[3], 'y': v[4], 'z': v[5]}}},
                log_time=stamp, publish_time=stamp)
        writer.finish()
    out = tmp_path / 'out.mcap'
    assert gfe(['replay', str(path), '--out', str(out), '--model', str(model_file)]) == 0
    data = bags.read_bag(out, require=(topics.FILTERED,))
    assert data.storage == 'mcap-file'
    got = data.series[topics.FILTERED].values[:, 2]
    idx, expect, _ = estimate_series(estimator, s.stamps_ns, s.values)
    assert idx.size == N
    np.testing.assert_array_equal(got, expect[:, 2])


# ----- over DDS ----------------------------------------------------------------------------
@pytest.fixture(scope='module')
def estimator_node(model_file, tmp_path_factory):
    log = tmp_path_factory.mktemp('node') / 'force_estimator.log'
    proc = start_node('grinding_force_estimator.nodes.force_estimator', [
        '-p', f'model_path:={model_file}', '-p', 'input_reliability:=reliable',
        '-p', 'input_depth:=5000', '-p', 'output_depth:=5000',
        # a pause of this process mid-bag must not reset the window (0.25 s by default); each
        # test's bag starts 3 s back in stamps, which resets it between tests
        '-p', 'max_silence:=10.0'], log_path=log)
    yield proc
    code = stop_process(proc)
    assert code == 0, f'node exit code {code}; log:\n{node_log(proc)}'


@pytest.fixture(scope='module')
def session():
    s = RosSession('replay_test')
    yield s
    s.close()


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize('storage,rate', [('mcap', 1.0), ('sqlite3', 3.0)])
def test_node_over_dds_equals_offline_replay(tmp_path, storage, rate, model_file,
                                             estimator_node, session):
    """`gfe replay --publish` into the running node: every sample arrives, = offline."""
    from geometry_msgs.msg import WrenchStamped
    from grinding_force_estimator.nodes.conversions import messages_to_arrays
    from grinding_force_estimator.nodes.bag_player import publish_bag
    bag = bags.write_bag(tmp_path / 'in', _series(seed=1), storage=storage)
    out = tmp_path / 'offline'
    assert gfe(['replay', str(bag), '--out', str(out), '--model', str(model_file)]) == 0
    offline = bags.read_bag(out, require=(topics.FILTERED,)).series[topics.FILTERED]

    if not hasattr(session, 'collector'):
        session.collector = Collector(session, WrenchStamped, '/ft_sensor/wrench_filtered')
        session.spin_in_background()
    col = session.collector
    col.take()
    assert session.spin_until(lambda: col.sub.get_publisher_count() > 0, timeout=60), \
        f'node output never matched; node log:\n{node_log(estimator_node)}'
    assert estimator_node.poll() is None, node_log(estimator_node)
    sent = publish_bag(bag, rate=rate, topics=[topics.WRIST], depth=5000,
                       wait_subscribers=60)
    assert sent == N
    session.spin_until(lambda: len(col) >= N, timeout=90)
    msgs = col.take()
    assert len(msgs) == N, f'lost {N - len(msgs)} of {N}; node log:\n{node_log(estimator_node)}'
    stamps, values = messages_to_arrays(msgs)
    order = np.argsort(stamps, kind='stable')
    np.testing.assert_array_equal(stamps[order], offline.stamps_ns)
    assert {m.header.frame_id for m in msgs} == {'ft_sensor'}
    # the node runs the network one window at a time, the replay in batches: the BLAS rounds
    # the two products differently (the features are bit-identical)
    np.testing.assert_allclose(values[order], offline.values, rtol=0, atol=1e-12)


# ----- recorded bags: other writers, topics and traffic; rates; streaming -------------------
import io  # noqa: E402

import sim_signals  # noqa: E402
from grinding_force_estimator.estimator.pipeline import (  # noqa: E402
    EstimatorPipeline, PipelineConfig)
from grinding_force_estimator.evaluation.replay import replay_offline, summary_text  # noqa: E402
from grinding_force_estimator.io import topics
from grinding_force_estimator.estimator.model_file import save_model

TOPIC = '/force_torque_sensor_broadcaster/wrench'


@pytest.fixture(scope='module')
def recording():
    return sim_signals.profile_trial((0.7, 3.5), 431, hold_s=2.0)


def _step_reference(est, stamps, values, log_ns, frame='tool0'):
    pipe = EstimatorPipeline(est, PipelineConfig())
    out = [pipe.step(s, frame, v, a) for s, v, a in zip(stamps.tolist(), values.tolist(),
                                                        log_ns.tolist())]
    return np.array(out), pipe


@pytest.mark.slow
@pytest.mark.parametrize('writer', ['rosbags-v9-sqlite3', 'mcap-ros2'])
def test_replay_of_a_recorded_bag_copies_every_topic(tmp_path, recording, writer, capsys):
    t = recording
    bag = sim_signals.write_foreign(tmp_path / 'rec', writer, (TOPIC, t['stamps'], t['wrist']))
    out = tmp_path / 'out'
    assert gfe(['replay', str(bag), '--out', str(out), '--wrench-topic', TOPIC]) == 0
    captured = capsys.readouterr()
    err = captured.out                  # the summary is the result: stdout
    assert 'outputs' not in captured.err, captured.err
    est = load_model(shipped_model_path())
    ref, pipe = _step_reference(est, t['stamps'], t['wrist'], t['stamps'] + 200_000)
    assert f"{t['stamps'].size} outputs: {pipe.reason_counts['ok']} estimates, " \
           f"{t['stamps'].size - pipe.reason_counts['ok']} low-pass fallback" in err, err
    with bags.open_bag(out, require=(TOPIC, topics.FILTERED)) as r:
        assert set(r.types) == {TOPIC, topics.FILTERED, '/tf', '/joint_states',
                                '/diagnostics'}
        with bags.open_bag(bag) as src:
            for topic in ('/tf', '/joint_states', '/diagnostics'):
                assert r.counts[topic] == src.counts[topic] > 0
                a = next(iter(r.chunks([topic])))[topic].payloads.as_list()
                b = next(iter(src.chunks([topic])))[topic].payloads.as_list()
                assert [bytes(x) for x in a] == [bytes(x) for x in b]      # copied raw
    filt = bags.read_bag(out, require=(topics.FILTERED,)).series[topics.FILTERED]
    np.testing.assert_allclose(filt.values[:, 2], ref, rtol=0, atol=1e-12)
    assert filt.frame_id == 'tool0'


@pytest.mark.parametrize('every', [10, 2])       # 100 Hz, 500 Hz
def test_replay_refuses_another_rate_or_writes_the_fallback_when_asked(tmp_path, recording,
                                                                       every, capsys):
    t = recording
    bag = bags.write_bag(tmp_path / 'slow', {TOPIC: bags.WrenchSeries(
        t['stamps'][::every], t['wrist'][::every], 'netft')})
    out = tmp_path / 'out'
    assert gfe(['replay', str(bag), '--out', str(out), '--wrench-topic', TOPIC]) == 2
    err = capsys.readouterr().err
    rate = 1000 // every
    assert f'the stream is at {rate:.1f} Hz but the model' in err and 'needs 1000 Hz' in err
    assert 'every output would be the low-pass fallback' in err and \
        '--allow-rate-mismatch' in err, err
    assert not out.exists() and not any(p.name.startswith('.out') for p in tmp_path.iterdir())
    assert gfe(['replay', str(bag), '--out', str(out), '--wrench-topic', TOPIC,
                '--allow-rate-mismatch']) == 0
    captured = capsys.readouterr()
    err, summary = captured.err, captured.out       # warnings on stderr, the result on stdout
    n = t['stamps'][::every].size
    assert f'WARNING {bag} topic {TOPIC}: the stream is at {rate:.1f} Hz' in err
    assert "WARNING: none of the" in err and 'WARNING' not in summary, captured
    assert f'{n} outputs: 0 estimates, {n} low-pass fallback (' in summary and \
        'rate_mismatch' in summary, summary


def test_streamed_replay_is_the_same_whatever_the_chunk_and_counts_gaps(tmp_path, recording):
    t = recording
    keep = np.ones(t['stamps'].size, bool)
    keep[3000:3200] = False                               # a 200 ms gap
    bag = bags.write_bag(tmp_path / 'gappy', {topics.WRIST: bags.WrenchSeries(
        t['stamps'][keep], t['wrist'][keep], 'ft_sensor')})
    outs = []
    for chunk in (bags.CHUNK_MESSAGES, 1000, 777):
        log = io.StringIO()
        s = replay_offline(bag, tmp_path / f'o{chunk}', chunk=chunk, progress=True, log=log)
        outs.append(bags.read_bag(tmp_path / f'o{chunk}', require=()).series[
            topics.FILTERED])
        assert s['resets'] == 1 and s['samples'] == keep.sum()
        bar = log.getvalue()
        assert '[replay] [' in bar and '100.0%' in bar and 'ETA' in bar, bar
    for o in outs[1:]:
        assert o.values.tobytes() == outs[0].values.tobytes()
        np.testing.assert_array_equal(o.stamps_ns, outs[0].stamps_ns)
    assert 'resets' in summary_text(s)


def test_summary_scores_the_output_against_a_reference_topic(tmp_path, recording):
    t = recording
    bag = sim_signals.write_foreign(tmp_path / 'rec', 'rosbags-v9-mcap',
                                    (TOPIC, t['stamps'], t['wrist']),
                                    ('/force_plate/wrench', t['stamps'], t['reference']))
    s = replay_offline(bag, tmp_path / 'out', wrench_topic=TOPIC,
                       reference_topic='/force_plate/wrench', chunk=3000)
    filt = bags.read_bag(tmp_path / 'out', require=()).series[topics.FILTERED]
    e = filt.values[:, 2] - t['reference'][:, 2]
    ref = s['reference']
    assert ref['n_outputs'] == e.size and ref['n_estimates'] == s['estimates'] > 0
    assert ref['rmse_outputs'] == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-12)
    assert f"against the reference /force_plate/wrench: RMSE {ref['rmse_estimates']:.4f} N " \
           f"over the model's {s['estimates']} valid estimates" in summary_text(s)
    assert replay_offline(bag, tmp_path / 'o2', wrench_topic=TOPIC)['reference'] is None
