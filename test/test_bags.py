"""Bag I/O: round trips in every storage, bare .mcap, CDR layout, refusals, atomic writes."""

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer

from grinding_force_estimator.io import bags
from grinding_force_estimator.io.bags import (WRENCH_TYPE, BagData, WrenchSeries, read_bag,
                                              wrench_fz, write_bag, write_bare_mcap)
from grinding_force_estimator.io.topics import METADATA as TOPIC_METADATA
from grinding_force_estimator.io.topics import REFERENCE as TOPIC_REFERENCE
from grinding_force_estimator.io.topics import WRIST as TOPIC_WRIST
from grinding_force_estimator.errors import BagError, InputError

T0 = 1_700_000_000_123_456_789
META = {'trial': 'data1_train_003', 'dataset': 'Data1', 'z_offset_mm': -1.0, 'seed': 3,
        'sensor': {'offset_n': 0.0, 'tare_weight_n': 2.0}, 'tags': ['a', 'b'], 'none': None}


def _series(n=500, seed=0):
    rng = np.random.default_rng(seed)
    stamps = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    wrist = WrenchSeries(stamps, rng.normal(0, 3, (n, 6)), 'ft_sensor',
                         log_ns=stamps + rng.integers(100_000, 400_000, n))
    ref = WrenchSeries(stamps.copy(), rng.normal(0, 3, (n, 6)), 'worktable')
    return {TOPIC_WRIST: wrist, TOPIC_REFERENCE: ref}


def _assert_same(got, want):
    assert set(got) == set(want)
    for topic, s in want.items():
        g = got[topic]
        assert g.stamps_ns.dtype == np.int64 and g.values.dtype == np.float64
        assert np.array_equal(g.stamps_ns, s.stamps_ns)
        assert np.array_equal(g.values, s.values)
        assert np.array_equal(g.log_ns, s.log_times_ns)
        assert g.frame_id == s.frame_id


@pytest.mark.parametrize('storage', bags.STORAGES)
def test_round_trip(tmp_path, storage):
    series = _series()
    path = write_bag(tmp_path / 'trial', series, META, storage=storage)
    assert path == tmp_path / 'trial' and (path / 'metadata.yaml').exists()
    data = read_bag(path)
    assert isinstance(data, BagData) and data.storage == storage and data.path == path
    _assert_same(data.series, series)
    assert data.metadata == META
    assert np.array_equal(wrench_fz(data.series[TOPIC_WRIST]), series[TOPIC_WRIST].values[:, 2])
    assert [p.name for p in tmp_path.iterdir()] == ['trial']   # no temporary leftovers


def test_bare_mcap_from_mcap_ros2_writer(tmp_path):
    series = _series(300, seed=1)
    path = write_bare_mcap(tmp_path / 'trial.mcap', series, META)
    data = read_bag(path)
    assert data.storage == 'mcap-file'
    _assert_same(data.series, series)
    assert data.metadata == META
    # the same file inside a directory without metadata.yaml
    (tmp_path / 'dir').mkdir()
    path.rename(tmp_path / 'dir' / 'x.mcap')
    _assert_same(read_bag(tmp_path / 'dir').series, series)


@pytest.mark.parametrize('frame', ['', 'a', 'ft_sensor', 'worktable', 'abcdefgh', 'x' * 13])
def test_cdr_matches_rosbags_typestore(frame):
    store = bags.typestore()
    s = WrenchSeries(np.array([-1_500_000_000, 0, T0], dtype=np.int64),
                     np.arange(18, dtype=float).reshape(3, 6) - 4.5, frame)
    buf = bags.encode_payloads(s)
    for i in range(3):
        msg = store.deserialize_cdr(buf[i].tobytes(), WRENCH_TYPE)
        assert bytes(store.serialize_cdr(msg, WRENCH_TYPE)) == buf[i].tobytes()
    back = bags.decode_payloads([r.tobytes() for r in buf], s.stamps_ns, '/t', 'p')
    slow = bags.decode_payloads_slow([r.tobytes() for r in buf], s.stamps_ns, '/t', 'p')
    for b in (back, slow):
        assert np.array_equal(b.stamps_ns, s.stamps_ns) and np.array_equal(b.values, s.values)
        assert b.frame_id == frame


def _raw_bag(path, topics, storage=StoragePlugin.MCAP):
    """A bag written with rosbags directly: topics = [(name, type, [messages])]."""
    store = bags.typestore()
    with Writer(path, version=9, storage_plugin=storage) as w:
        for k, (topic, msgtype, msgs) in enumerate(topics):
            conn = w.add_connection(topic, msgtype, typestore=store)
            for i, m in enumerate(msgs):
                w.write(conn, T0 + i * 1_000_000 + k, bytes(store.serialize_cdr(m, msgtype)))
    return path


def _wrench_msg(frame, i=0):
    store = bags.typestore()
    t = store.types
    stamp = t['builtin_interfaces/msg/Time'](sec=1, nanosec=i)
    vec = t['geometry_msgs/msg/Vector3']
    return t[WRENCH_TYPE](header=t['std_msgs/msg/Header'](stamp=stamp, frame_id=frame),
                          wrench=t['geometry_msgs/msg/Wrench'](force=vec(x=1.0, y=2.0, z=i),
                                                               torque=vec(x=0.0, y=0.0, z=0.0)))


def test_refuses_missing_path(tmp_path):
    with pytest.raises(BagError, match=r'nope: no such bag'):
        read_bag(tmp_path / 'nope')
    (tmp_path / 'plain').mkdir()
    with pytest.raises(BagError, match=r'plain: not a rosbag2 directory'):
        read_bag(tmp_path / 'plain')


def test_refuses_truncated_mcap(tmp_path):
    path = write_bag(tmp_path / 'trial', _series(2000), META)
    (mcap,) = path.glob('*.mcap')
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) // 2])
    with pytest.raises(BagError, match=r'trial: cannot read the bag \(truncated or corrupt'):
        read_bag(path)
    bare = write_bare_mcap(tmp_path / 'bare.mcap', _series(2000))
    data = bare.read_bytes()
    bare.write_bytes(data[:len(data) // 2])
    with pytest.raises(BagError, match=r'bare\.mcap: cannot read the bag'):
        read_bag(bare)


def test_refuses_corrupt_sqlite(tmp_path):
    path = write_bag(tmp_path / 'trial', _series(), META, storage='sqlite3')
    (db,) = path.glob('*.db3')
    data = bytearray(db.read_bytes())
    data[:4096] = b'\xa5' * 4096
    db.write_bytes(bytes(data))
    with pytest.raises(BagError, match=r'trial: cannot read the bag \(truncated or corrupt'):
        read_bag(path)


def test_refuses_empty_bag(tmp_path):
    path = _raw_bag(tmp_path / 'empty', [(TOPIC_WRIST, WRENCH_TYPE, [])])
    with pytest.raises(BagError, match=r'empty: the bag is empty'):
        read_bag(path)
    with pytest.raises(BagError, match=r'refusing to write an empty bag'):
        write_bag(tmp_path / 'e2', {TOPIC_WRIST: WrenchSeries(np.zeros(0, np.int64),
                                                               np.zeros((0, 6)), 'ft_sensor')})
    assert not (tmp_path / 'e2').exists()


def test_required_topic_missing_or_without_messages(tmp_path):
    series = _series()
    path = write_bag(tmp_path / 'ref_only', {TOPIC_REFERENCE: series[TOPIC_REFERENCE]})
    with pytest.raises(BagError, match=r"ref_only: required topic '/ft_sensor/wrench' is miss"):
        read_bag(path)
    data = read_bag(path, require=())
    assert list(data.series) == [TOPIC_REFERENCE] and data.metadata == {}
    path = _raw_bag(tmp_path / 'silent', [(TOPIC_WRIST, WRENCH_TYPE, []),
                                          (TOPIC_REFERENCE, WRENCH_TYPE,
                                           [_wrench_msg('worktable')])])
    with pytest.raises(BagError, match=r"required topic '/ft_sensor/wrench' has no messages"):
        read_bag(path)


def test_refuses_wrong_type(tmp_path):
    store = bags.typestore()
    text = store.types['std_msgs/msg/String'](data='hello')
    path = _raw_bag(tmp_path / 'wrong', [(TOPIC_WRIST, 'std_msgs/msg/String', [text])])
    with pytest.raises(BagError, match=r"topic '/ft_sensor/wrench' has type "
                                       r"\['std_msgs/msg/String'\], expected geometry_msgs"):
        read_bag(path)
    path = _raw_bag(tmp_path / 'wrong_meta', [(TOPIC_WRIST, WRENCH_TYPE, [_wrench_msg('f')]),
                                              (TOPIC_METADATA, WRENCH_TYPE, [_wrench_msg('f')])])
    with pytest.raises(BagError, match=r"'/trial/metadata' has type"):
        read_bag(path)
    path = _raw_bag(tmp_path / 'bad_json', [(TOPIC_WRIST, WRENCH_TYPE, [_wrench_msg('f')]),
                                            (TOPIC_METADATA, 'std_msgs/msg/String',
                                             [store.types['std_msgs/msg/String'](data='{no')])])
    with pytest.raises(BagError, match=r"'/trial/metadata' is not a JSON"):
        read_bag(path)


def test_topics_selection_and_slow_path(tmp_path):
    msgs = [_wrench_msg('ft_sensor', i) for i in range(5)]
    path = _raw_bag(tmp_path / 'b', [(TOPIC_WRIST, WRENCH_TYPE, msgs),
                                     ('/other/wrench', WRENCH_TYPE, msgs[:2]),
                                     ('/chatter', 'std_msgs/msg/String', [])],
                    storage=StoragePlugin.SQLITE3)
    assert set(read_bag(path).series) == {TOPIC_WRIST, '/other/wrench'}
    data = read_bag(path, topics=[TOPIC_REFERENCE])   # absent but not required: skipped
    assert set(data.series) == {TOPIC_WRIST}
    assert np.array_equal(wrench_fz(data.series[TOPIC_WRIST]), np.arange(5.0))
    assert np.array_equal(data.series[TOPIC_WRIST].stamps_ns, 1_000_000_000 + np.arange(5))
    with pytest.raises(BagError, match=r"topic '/chatter' has type"):
        read_bag(path, topics=['/chatter'])
    mixed = _raw_bag(tmp_path / 'mixed', [(TOPIC_WRIST, WRENCH_TYPE,
                                           [_wrench_msg('a'), _wrench_msg('bb')])])
    with pytest.raises(BagError, match=r"mixes frame_ids \['a', 'bb'\]"):
        read_bag(mixed)


def test_refuses_overwrite_and_replaces_when_asked(tmp_path):
    series = _series()
    path = write_bag(tmp_path / 'trial', series, META)
    with pytest.raises(BagError, match=r'trial exists already; pass overwrite=True'):
        write_bag(path, series)
    other = _series(seed=9)
    write_bag(path, other, {'v': 2}, storage='sqlite3', overwrite=True)
    data = read_bag(path)
    assert data.storage == 'sqlite3' and data.metadata == {'v': 2}
    _assert_same(data.series, other)
    (tmp_path / 'notabag').mkdir()
    with pytest.raises(BagError, match=r'not a rosbag2 directory .* even with overwrite=True'):
        write_bag(tmp_path / 'notabag', series, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ['notabag', 'trial']


def test_failure_mid_way_leaves_nothing(tmp_path, monkeypatch):
    from grinding_force_estimator.io import mcapfile
    real = mcapfile.McapWriter._chunk

    def full(self, *args):
        raise OSError('disk full (simulated)')

    monkeypatch.setattr(mcapfile.McapWriter, '_chunk', full)
    with pytest.raises(BagError, match=r'trial: writing the mcap bag failed: disk full'):
        write_bag(tmp_path / 'trial', _series(), META)
    assert list(tmp_path.iterdir()) == []
    # an existing bag survives a failed overwrite
    monkeypatch.setattr(mcapfile.McapWriter, '_chunk', real)
    path = write_bag(tmp_path / 'trial', _series(), META)
    monkeypatch.setattr(mcapfile.McapWriter, '_chunk', full)
    with pytest.raises(BagError, match='disk full'):
        write_bag(path, _series(seed=5), overwrite=True)
    monkeypatch.setattr(mcapfile.McapWriter, '_chunk', real)
    _assert_same(read_bag(path).series, _series())
    assert [p.name for p in tmp_path.iterdir()] == ['trial']


def test_input_validation():
    with pytest.raises(InputError, match=r'stamps_ns shape \(3,\) dtype float64'):
        WrenchSeries(np.zeros(3), np.zeros((3, 6)), 'f')
    with pytest.raises(InputError, match=r'values shape \(3, 5\)'):
        WrenchSeries(np.zeros(3, np.int64), np.zeros((3, 5)), 'f')
    # non-finite samples are kept as recorded and counted, never silently dropped
    nan = WrenchSeries(np.zeros(2, np.int64), np.array([[0.0] * 6, [np.nan] * 6]), 'f')
    assert nan.non_finite_rows.tolist() == [1]
    with pytest.raises(InputError, match=r'log_ns shape \(2,\): expected \(3,\)'):
        WrenchSeries(np.zeros(3, np.int64), np.zeros((3, 6)), 'f', log_ns=np.zeros(2, int))
    with pytest.raises(InputError, match='frame_id=3'):
        WrenchSeries(np.zeros(1, np.int64), np.zeros((1, 6)), 3)
    s = WrenchSeries(np.arange(3, dtype=np.int32), np.zeros((3, 6), np.float32), 'f')
    assert s.stamps_ns.dtype == np.int64 and s.values.dtype == np.float64
    with pytest.raises(InputError, match=r"topic 'wrench': expected an absolute topic"):
        write_bag('/tmp/never', {'wrench': s})
    with pytest.raises(InputError, match='reserved for the trial metadata'):
        write_bag('/tmp/never', {TOPIC_METADATA: s})
    with pytest.raises(InputError, match='metadata is not JSON-serialisable'):
        write_bag('/tmp/never', {TOPIC_WRIST: s}, {'x': object()})
    with pytest.raises(BagError, match=r"storage='rosbag1'"):
        write_bag('/tmp/never', {TOPIC_WRIST: s}, storage='rosbag1')
    with pytest.raises(InputError, match='wrench_fz expects a WrenchSeries'):
        wrench_fz(np.zeros((3, 6)))


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_non_finite_samples_survive_a_round_trip(tmp_path, storage):
    values = np.zeros((5, 6))
    values[2, 2] = np.nan
    values[3, 0] = np.inf
    s = WrenchSeries(np.arange(5, dtype=np.int64) * 1_000_000, values, 'ft_sensor')
    path = write_bag(tmp_path / 'nan', {'/ft_sensor/wrench': s}, storage=storage)
    back = read_bag(path).series['/ft_sensor/wrench']
    assert back.non_finite_rows.tolist() == [2, 3]
    assert np.isnan(back.values[2, 2]) and np.isinf(back.values[3, 0])


# ----- bags of other tools, chunked reading, incremental writing -----------------------------
import sim_signals  # noqa: E402


@pytest.fixture(scope='module')
def signal():
    return sim_signals.profile_trial((1.0, 3.0), 401)


@pytest.mark.slow
@pytest.mark.parametrize('writer', sim_signals.FOREIGN)
def test_bags_of_other_writers_with_other_traffic(tmp_path, signal, writer):
    t = signal
    path = sim_signals.write_foreign(tmp_path / 'rec', writer,
                                     ('/force_torque_sensor_broadcaster/wrench', t['stamps'],
                                      t['wrist']), ('/netft_data', t['stamps'], t['reference']))
    with bags.open_bag(path, require=('/netft_data',)) as r:
        assert set(r.types) == {'/force_torque_sensor_broadcaster/wrench', '/netft_data', '/tf',
                                '/joint_states', '/diagnostics'}
        assert r.wrench_topics() == ['/force_torque_sensor_broadcaster/wrench', '/netft_data']
        assert r.counts['/netft_data'] == t['stamps'].size and r.metadata == {}
        # chunked reading: log-time order across chunks, every message once
        got, last = [], -1
        for chunk in r.chunks(['/netft_data', '/tf'], max_messages=1000):
            assert sum(len(c) for c in chunk.values()) <= 1000
            for tc in chunk.values():
                assert tc.log_ns[0] >= last
            last = max(int(tc.log_ns[-1]) for tc in chunk.values())
            if '/netft_data' in chunk:
                got.append(chunk['/netft_data'].wrenches())
    data = read_bag(path, topics=['/netft_data'], require=('/netft_data',))
    s = data.series['/netft_data']
    np.testing.assert_array_equal(s.values, t['reference'])
    np.testing.assert_array_equal(s.stamps_ns, t['stamps'])
    np.testing.assert_array_equal(s.log_ns, t['stamps'] + 200_000)
    np.testing.assert_array_equal(np.concatenate([g.values for g in got]), t['reference'])
    assert set(read_bag(path, require=()).series) == {'/force_torque_sensor_broadcaster/wrench',
                                                      '/netft_data'}


def test_writer_is_incremental_atomic_and_readable_by_other_readers(tmp_path, signal):
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader
    t = signal
    path = tmp_path / 'out'
    with bags.BagWriter(path) as w:
        w.write_metadata({'k': 1}, int(t['stamps'][0]))
        for s in range(0, t['stamps'].size, 3000):       # chunks, two topics merged
            sl = slice(s, s + 3000)
            w.write_series({TOPIC_WRIST: WrenchSeries(t['stamps'][sl], t['wrist'][sl], 'a'),
                            TOPIC_REFERENCE: WrenchSeries(t['stamps'][sl] + 1,
                                                          t['reference'][sl], 'b')})
            assert not path.exists()                     # nothing there until closed
    assert read_bag(path).metadata == {'k': 1}
    with Reader(path) as r:                              # rosbags: every message, in order
        msgs = [(c.topic, ts) for c, ts, _ in r.messages()]
        assert len(msgs) == 2 * t['stamps'].size + 1
        assert [ts for _, ts in msgs] == sorted(ts for _, ts in msgs)
        conn = next(c for c in r.connections if c.topic == TOPIC_WRIST)
        raw = next(raw for c, _, raw in r.messages([conn]))
        assert bags.typestore().deserialize_cdr(raw, WRENCH_TYPE).wrench.force.z == \
            t['wrist'][0, 2]
    (mcap,) = path.glob('*.mcap')
    with open(mcap, 'rb') as f:                           # mcap's reader, CRCs checked
        n = sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages())
    assert n == 2 * t['stamps'].size + 1
    # abort (or an exception in the block) leaves nothing, an existing bag intact
    with pytest.raises(RuntimeError, match='stop'):
        with bags.BagWriter(path, overwrite=True) as w:
            w.write_series({TOPIC_WRIST: WrenchSeries(t['stamps'], t['wrist'] * 2, 'a')})
            raise RuntimeError('stop')
    np.testing.assert_array_equal(read_bag(path).series[TOPIC_WRIST].values, t['wrist'])
    assert sorted(p.name for p in tmp_path.iterdir()) == ['out']
    with pytest.raises(BagError, match='refusing to write an empty bag'):
        bags.BagWriter(tmp_path / 'empty').close()
    assert sorted(p.name for p in tmp_path.iterdir()) == ['out']


def test_directory_named_dot_bag_and_ros1_files(tmp_path, signal):
    t = signal
    path = write_bag(tmp_path / 'session.bag', {TOPIC_WRIST: WrenchSeries(
        t['stamps'], t['wrist'], 'ft_sensor')}, storage='sqlite3')
    np.testing.assert_array_equal(read_bag(path).series[TOPIC_WRIST].values, t['wrist'])
    ros1 = tmp_path / 'old.bag'
    ros1.write_bytes(b'#ROSBAG V2.0\n' + bytes(100))
    with pytest.raises(BagError, match=r'old\.bag: a ROS 1 bag file, not rosbag2; convert it '
                                       r'with rosbags-convert'):
        read_bag(ros1)


def test_mcap_without_summary_is_read_message_by_message(tmp_path, signal):
    """A recording cut off before its summary (the recorder was killed): rosbags' reader reads
    what the chunks hold when it can; a half-written chunk is a clear error."""
    t = signal
    path = write_bare_mcap(tmp_path / 'x.mcap', {TOPIC_WRIST: WrenchSeries(
        t['stamps'], t['wrist'], 'ft_sensor')})
    data = path.read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:len(data) * 3 // 4])
    with pytest.raises(BagError, match=r'cut\.mcap: cannot read the bag \(truncated or corrupt'):
        read_bag(cut)
