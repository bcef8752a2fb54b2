"""Simulated signals shared by the test modules, computed once per test session (cached).

Everything is made from the simulator's 'profile' trials (several contacts per trial at known
contact times, with the honest sensor model), so the bag tests use realistic signals without
any large file in the repository.
"""

import functools

import numpy as np

from grinding_force_estimator.sim.scenarios import (TrialSpec, profile_duration_s, run_trial,
                                                    step_profile)
from grinding_force_estimator.sim.sensor import SensorParams

#: Force levels [N] of the contacts of the detection trials: 24 contacts, light ones included.
DETECTION_LEVELS = ((0.5, 6.5, 1.0, 3.0), (0.7, 2.0, 5.0, 0.5), (4.0, 0.6, 1.5, 6.0),
                    (0.8, 3.5, 0.5, 2.5), (5.5, 1.2, 0.9, 4.5), (0.5, 2.2, 6.5, 0.75))


@functools.lru_cache(maxsize=None)
def profile_trial(levels, seed, hold_s=1.5, air_s=1.0, transition_s=0.001):
    """One simulated 'profile' trial, a contact per entry of ``levels`` (a tuple of force
    levels [N] or of tuples of levels: steps within a contact), cut at its tare.

    Returns a dict: ``stamps`` int64 [ns], ``wrist``, ``reference`` ``[shape=(n, 6)]``,
    ``contact_force`` [N], ``contacts`` (the metadata's true contact times) and the
    ``metadata``. Do not modify the arrays (shared by the session).
    """
    contacts = tuple(step_profile(lv if isinstance(lv, tuple) else (lv,), hold_s,
                                  transition_s) for lv in levels)
    spec = TrialSpec(kind='profile', contacts=contacts, seed=seed, sensor=SensorParams(),
                     force_command_n=0.0, air_s=air_s,
                     duration_s=profile_duration_s(contacts, air_s=air_s))
    r = run_trial(spec)
    k0 = int(np.searchsorted(r.stamps_ns, r.metadata['tare_ns'])) + 1
    out = {'stamps': r.stamps_ns[k0:], 'wrist': r.wrist[k0:], 'reference': r.reference[k0:],
           'contact_force': r.contact_force[k0:], 'contacts': r.metadata['contacts'],
           'metadata': r.metadata}
    for v in out.values():
        if isinstance(v, np.ndarray):
            v.setflags(write=False)
    return out


def air_trial(seconds=12.0, seed=5):
    """The tool in the air only, spindle running (the in-air part of a trial after the last
    contact): wrist and reference ``[shape=(n, 6)]`` and stamps."""
    t = profile_trial((1.0,), seed, hold_s=1.0, air_s=seconds)
    end = int(np.searchsorted(t['stamps'], t['contacts'][-1]['end_ns'])) + 500
    return {'stamps': t['stamps'][end:], 'wrist': t['wrist'][end:],
            'reference': t['reference'][end:]}


# ----- bags this package did not write ------------------------------------------------------
#: Writers of "foreign" bags: rosbags' Writer (rosbag2 versions 8 and 9, both storages) and the
#: mcap ROS 2 writer (a bare .mcap, as the mcap tools write it).
FOREIGN = ('rosbags-v8-mcap', 'rosbags-v9-sqlite3', 'rosbags-v8-sqlite3', 'rosbags-v9-mcap',
           'mcap-ros2')


def _other_traffic(stamps):
    """tf at 100 Hz, joint states at 250 Hz, diagnostics at 1 Hz over the span of
    ``stamps``: ``[(topic, type, [(log_ns, message)])]`` as rosbags typestore messages."""
    from grinding_force_estimator.io import bags
    t = bags.typestore().types
    stamp = t['builtin_interfaces/msg/Time']

    def header(ns, frame):
        return t['std_msgs/msg/Header'](stamp=stamp(sec=int(ns // 10**9),
                                                    nanosec=int(ns % 10**9)), frame_id=frame)

    t0, t1 = int(stamps[0]), int(stamps[-1])
    tf, js, diag = [], [], []
    for ns in range(t0, t1, 10_000_000):
        tr = t['geometry_msgs/msg/Transform'](
            translation=t['geometry_msgs/msg/Vector3'](x=0.1, y=0.0, z=0.5),
            rotation=t['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0))
        tf.append((ns, t['tf2_msgs/msg/TFMessage'](transforms=[
            t['geometry_msgs/msg/TransformStamped'](header=header(ns, 'base'),
                                                   child_frame_id='tool0', transform=tr)])))
    for ns in range(t0, t1, 4_000_000):
        js.append((ns, t['sensor_msgs/msg/JointState'](
            header=header(ns, ''), name=['j1', 'j2', 'j3'], position=np.zeros(3),
            velocity=np.zeros(3), effort=np.zeros(0))))
    for ns in range(t0, t1, 1_000_000_000):
        st = t['diagnostic_msgs/msg/DiagnosticStatus'](level=0, name='ft', message='ok',
                                                      hardware_id='netft', values=[])
        diag.append((ns, t['diagnostic_msgs/msg/DiagnosticArray'](header=header(ns, ''),
                                                                  status=[st])))
    return [('/tf', 'tf2_msgs/msg/TFMessage', tf), ('/joint_states', 'sensor_msgs/msg/JointState',
                                                    js),
            ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', diag)]


def write_foreign(path, writer, wrench, reference=None, traffic=True, frame='tool0'):
    """Write a bag as another tool would: ``writer`` one of :data:`FOREIGN`; ``wrench`` and
    ``reference`` ``(topic, stamps [ns], values [shape=(n, 6)])`` (log time = stamp + 0.2 ms);
    ``traffic``: also tf, joint states and diagnostics. No trial metadata. Returns the path
    (``path`` with ``.mcap`` appended for 'mcap-ros2')."""
    from pathlib import Path
    from grinding_force_estimator.io import bags, cdr
    store = bags.typestore()
    streams = [s for s in (wrench, reference) if s is not None]
    others = _other_traffic(wrench[1]) if traffic else []
    if writer == 'mcap-ros2':
        from mcap_ros2.writer import Writer
        path = Path(str(path) + '.mcap')
        with open(path, 'wb') as f:
            w = Writer(f)
            schema = w.register_msgdef(bags.WRENCH_TYPE, bags.msgdef(bags.WRENCH_TYPE)[0])
            for topic, stamps, values in streams:
                for ns, v in zip(stamps.tolist(), values.tolist()):
                    sec, nsec = divmod(ns, 10**9)
                    w.write_message(topic, schema, {
                        'header': {'stamp': {'sec': sec, 'nanosec': nsec}, 'frame_id': frame},
                        'wrench': {'force': {'x': v[0], 'y': v[1], 'z': v[2]},
                                   'torque': {'x': v[3], 'y': v[4], 'z': v[5]}}},
                        log_time=ns + 200_000, publish_time=ns)
            for topic, msgtype, msgs in others:
                sch = w.register_msgdef(msgtype, bags.msgdef(msgtype)[0])
                for ns, m in msgs:
                    w.write_message(topic, sch, _as_dict(m), log_time=ns, publish_time=ns)
            w.finish()
        return path
    from rosbags.rosbag2 import StoragePlugin, Writer
    _, version, storage = writer.split('-')
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    with Writer(path, version=int(version[1:]), storage_plugin=plugin) as w:
        for topic, stamps, values in streams:
            conn = w.add_connection(topic, bags.WRENCH_TYPE, typestore=store)
            rows = cdr.encode_wrenches(stamps, values, frame)
            for ns, row in zip(stamps.tolist(), rows):
                w.write(conn, ns + 200_000, row.tobytes())
        for topic, msgtype, msgs in others:
            conn = w.add_connection(topic, msgtype, typestore=store)
            for ns, m in msgs:
                w.write(conn, ns, bytes(store.serialize_cdr(m, msgtype)))
    return Path(path)


def _as_dict(msg):
    """A rosbags message as the nested dicts mcap_ros2's writer takes."""
    import dataclasses
    if dataclasses.is_dataclass(msg):
        return {f.name: _as_dict(getattr(msg, f.name)) for f in dataclasses.fields(msg)
                if f.name != '__msgtype__'}
    if isinstance(msg, (list, tuple)):
        return [_as_dict(m) for m in msg]
    if isinstance(msg, np.ndarray):
        return msg.tolist()
    return msg
