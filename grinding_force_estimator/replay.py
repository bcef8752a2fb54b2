"""Bag replay: the estimator run offline over a bag, and a bag published over ROS.

* :func:`estimate_series` - the node's output for a whole wrist series, computed in batch
  with :meth:`Estimator.estimate_signal`, under exactly the node's input policy
  (:class:`~grinding_force_estimator.nodes._common.InputGuard`: non-finite and out-of-order
  samples dropped, reset + warm-up after a gap, a jump back or a frame change) and warm-up
  (the low-passed ``force.z`` until the buffer is full). Tested equal to the node over DDS.
* :func:`replay_offline` - ``gfe replay BAG --out OUT``: read a bag (rosbag2 mcap/sqlite3
  directory or bare .mcap), write a new bag with its topics plus ``/ft_sensor/wrench_filtered``.
* :func:`publish_bag` - ``gfe replay BAG --publish``: publish the bag's wrench topics at their
  recorded pace (a stand-in for ``ros2 bag play``); rclpy is imported only there.
"""

import math
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from grinding_force_estimator.errors import BagError, ConfigError
from grinding_force_estimator.models import LowPassFilter
from grinding_force_estimator.nodes._common import (INVALID_OUTPUT_MODES, PASSTHROUGH_MODES,
                                                    WARMUP_MODES, EstimatorPipeline,
                                                    InputGuard, validate_choice)

TOPIC_WRIST = '/ft_sensor/wrench'
TOPIC_FILTERED = '/ft_sensor/wrench_filtered'


def guard_actions(stamps_ns, values, frame_id, max_gap_s=0.05, sample_rate_hz=1000.0):
    """:meth:`InputGuard.check` for every sample; ``[shape=(n,)]`` int8 actions."""
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    finite = np.isfinite(np.asarray(values, dtype=np.float64)).all(axis=1)
    guard = InputGuard(int(round(max_gap_s * 1e9)), int(round(1e9 / sample_rate_hz)))
    check = guard.check
    return np.fromiter((check(s, frame_id, f) for s, f in zip(stamps_ns.tolist(),
                                                                finite.tolist())),
                       dtype=np.int8, count=stamps_ns.size), guard


def estimate_series(estimator, stamps_ns, values, frame_id='ft_sensor', sample_rate_hz=None,
                    warmup='lowpass', passthrough='raw', decimation=1, max_gap_s=0.05,
                    lowpass_cutoff_hz=5.0, invalid_output='fallback', saturation_n=math.inf):
    """What the force_estimator node publishes for a wrist series, computed in batch.

    ``stamps_ns`` int64 ``[shape=(n,)]`` [ns], ``values`` ``[shape=(n, 6)]`` [N, N m].
    Returns ``(index, out_values)``: ``index`` int64 ``[shape=(m,)]`` the input samples that
    get an output (their stamps and header are the input's) and ``out_values``
    ``[shape=(m, 6)]`` with ``force.z`` the estimate [N]. Parameters as the node's.

    With ``invalid_output='estimate'``, no saturation limit and regular 1-period stamps the
    batch :meth:`Estimator.estimate_signal` is used (fast); otherwise (self-diagnosis and
    fallback, saturation, rate checks) the node's own :class:`EstimatorPipeline` runs sample
    by sample, so the output is the node's exactly.
    """
    validate_choice('warmup', warmup, WARMUP_MODES)
    validate_choice('invalid_output', invalid_output, INVALID_OUTPUT_MODES)
    validate_choice('passthrough', passthrough, PASSTHROUGH_MODES)
    if not (isinstance(decimation, (int, np.integer)) and decimation >= 1):
        raise ConfigError(f'decimation={decimation!r}: must be an integer >= 1')
    fs = float(sample_rate_hz or estimator.feature_config.sample_rate_hz)
    if abs(fs - estimator.feature_config.sample_rate_hz) > 1e-6 * fs:
        raise ConfigError(f'sample_rate_hz={fs!r} does not match the model '
                          f'{estimator.name!r} ({estimator.feature_config.sample_rate_hz} Hz)')
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2 or values.shape[1] != 6 or values.shape[0] != len(stamps_ns):
        raise ConfigError(f'values must be (n, 6) with n = len(stamps_ns), got {values.shape}')
    actions, _ = guard_actions(stamps_ns, values, frame_id, max_gap_s, fs)
    kept = np.flatnonzero(actions <= InputGuard.RESET)
    period = 1e9 / fs
    regular = np.all(np.abs(np.diff(np.asarray(stamps_ns, np.int64)[kept]) - period)
                     <= 0.25 * period)
    if invalid_output != 'estimate' or math.isfinite(saturation_n) or not regular:
        return _estimate_stream(estimator, stamps_ns, values, frame_id, fs, warmup,
                                passthrough, int(decimation), max_gap_s, lowpass_cutoff_hz,
                                invalid_output, saturation_n)
    starts = np.flatnonzero(actions[kept] == InputGuard.RESET)
    bounds = [0] + [int(s) for s in starts if s > 0] + [kept.size]
    w = estimator.warmup_samples
    out_idx, out_vals = [], []
    for a, b in zip(bounds[:-1], bounds[1:]):
        seg = kept[a:b]
        if seg.size == 0:
            continue
        fz = values[seg, 2]
        est = estimator.estimate_signal(fz) if seg.size > w else np.empty(0)
        if warmup == 'lowpass':
            warm = LowPassFilter(lowpass_cutoff_hz, fs).filter(fz[:min(w, seg.size)]) \
                if w else np.empty(0)
            z = np.concatenate([warm, est])
            idx_local = np.arange(seg.size)
        else:
            z = est
            idx_local = np.arange(w, seg.size)
        seg_vals = values[seg].copy()
        if passthrough == 'lowpass':
            cols = [0, 1, 3, 4, 5]
            seg_vals[:, cols] = LowPassFilter(lowpass_cutoff_hz, fs).filter(
                seg_vals[:, cols], axis=0)
        seg_vals = seg_vals[idx_local]
        seg_vals[:, 2] = z
        take = slice(None, None, int(decimation))
        out_idx.append(seg[idx_local][take])
        out_vals.append(seg_vals[take])
    if not out_idx:
        return np.empty(0, dtype=np.int64), np.empty((0, 6))
    return np.concatenate(out_idx).astype(np.int64), np.concatenate(out_vals)


def _estimate_stream(estimator, stamps_ns, values, frame_id, fs, warmup, passthrough,
                     decimation, max_gap_s, lowpass_cutoff_hz, invalid_output, saturation_n):
    pipe = EstimatorPipeline(estimator, fs, warmup=warmup, passthrough=passthrough,
                             decimation=decimation, max_gap_s=max_gap_s,
                             lowpass_cutoff_hz=lowpass_cutoff_hz,
                             invalid_output=invalid_output, saturation_n=saturation_n)
    idx, out = [], []
    for i, (s, v) in enumerate(zip(np.asarray(stamps_ns, np.int64).tolist(),
                                   values.tolist())):
        z = pipe.step(s, frame_id, v)
        if z is None:
            continue
        row = list(v)
        row[2] = z
        if passthrough == 'lowpass':
            o = pipe.others
            row[0], row[1], row[3], row[4], row[5] = o
        idx.append(i)
        out.append(row)
    if not idx:
        return np.empty(0, dtype=np.int64), np.empty((0, 6))
    return np.array(idx, dtype=np.int64), np.array(out, dtype=np.float64)


def replay_offline(bag, out, model_path=None, storage='mcap', overwrite=False, warmup='lowpass',
                   passthrough='raw', decimation=1, max_gap_s=0.05, lowpass_cutoff_hz=5.0,
                   invalid_output='fallback', saturation_n=math.inf):
    """Read ``bag``, estimate, write ``out`` with the input topics + the filtered wrench.

    The output is written under a temporary name and renamed when complete, so an error
    (:class:`BagError`, :class:`ModelFileError`, ...) never leaves a partial ``out``.
    Returns a summary dict.
    """
    from grinding_force_estimator import bags
    from grinding_force_estimator.models import load_model, shipped_model_path
    out = Path(out)
    if out.exists() and not overwrite:
        raise BagError(f'output {str(out)!r} exists (use --overwrite)')
    if not out.parent.is_dir():
        raise BagError(f'output directory {str(out.parent)!r} does not exist')
    if Path(bag).resolve() == out.resolve():
        raise BagError(f'output {str(out)!r} is the input bag')
    estimator = load_model(model_path or shipped_model_path())
    data = bags.read_bag(bag, require=(bags.TOPIC_WRIST,))
    wrist = data.series[bags.TOPIC_WRIST]
    if len(wrist.stamps_ns) == 0:
        raise BagError(f'{str(bag)!r}: {bags.TOPIC_WRIST} has no messages')
    idx, vals = estimate_series(estimator, wrist.stamps_ns, wrist.values, wrist.frame_id,
                                warmup=warmup, passthrough=passthrough, decimation=decimation,
                                max_gap_s=max_gap_s, lowpass_cutoff_hz=lowpass_cutoff_hz,
                                invalid_output=invalid_output, saturation_n=saturation_n)
    series = {k: v for k, v in data.series.items() if k != bags.TOPIC_FILTERED}
    log_ns = None if getattr(wrist, 'log_ns', None) is None else np.asarray(wrist.log_ns)[idx]
    series[bags.TOPIC_FILTERED] = bags.WrenchSeries(
        np.asarray(wrist.stamps_ns, dtype=np.int64)[idx], vals, wrist.frame_id, log_ns=log_ns)
    metadata = data.metadata or None
    if out.suffix == '.mcap':
        tmp = out.with_name(f'.{out.name}.tmp-{os.getpid()}.mcap')
        _remove(tmp)
        try:
            bags.write_bare_mcap(tmp, series, metadata=metadata)
            os.replace(tmp, out)
        finally:
            _remove(tmp)
    else:       # rosbag2 directory; bags.write_bag writes atomically itself
        bags.write_bag(out, series, metadata=metadata, storage=storage, overwrite=overwrite)
    return {'bag': str(bag), 'out': str(out), 'model': estimator.name,
            'samples': int(len(wrist.stamps_ns)), 'estimates': int(idx.size),
            'dropped': int(len(wrist.stamps_ns) - idx.size), 'topics': sorted(series)}


def _remove(path):
    path = Path(path)
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def bag_messages(data, topics=None):
    """All wrench samples of ``data`` (a ``BagData``) merged in log-time order.

    Returns a list of ``(time_ns, topic, stamp_ns, values (6,), frame_id)``; ``time_ns`` is the
    log time when the bag has it, else the header stamp.
    """
    events = []
    for topic, s in data.series.items():
        if topics is not None and topic not in topics:
            continue
        if not hasattr(s, 'stamps_ns') or not hasattr(s, 'values'):
            continue
        stamps = np.asarray(s.stamps_ns, dtype=np.int64)
        log = stamps if getattr(s, 'log_ns', None) is None else np.asarray(s.log_ns, np.int64)
        for t, st, v in zip(log.tolist(), stamps.tolist(), np.asarray(s.values)):
            events.append((t, topic, st, v, s.frame_id))
    events.sort(key=lambda e: e[0])
    return events


def publish_bag(bag, rate=1.0, topics=None, reliable=True, depth=1000, wait_subscribers=0.0,
                node_name='gfe_replay', log=sys.stderr):
    """Publish a bag's WrenchStamped topics over ROS at ``rate`` x the recorded pace.

    ``wait_subscribers`` [s]: wait up to this long for a subscriber on every topic first.
    Returns the number of messages published. Stand-in for ``ros2 bag play``.
    """
    from grinding_force_estimator import bags
    if not (rate > 0):
        raise ConfigError(f'rate={rate!r}: must be > 0')
    data = bags.read_bag(bag, require=())
    events = bag_messages(data, topics)
    if not events:
        raise BagError(f'{str(bag)!r} has no wrench messages to publish')
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from grinding_force_estimator.cdr import encode_wrench
    own = not rclpy.ok()
    if own:
        rclpy.init()
    node = rclpy.create_node(node_name)
    try:
        qos = QoSProfile(depth=depth)
        if not reliable:
            qos.reliability = ReliabilityPolicy.BEST_EFFORT
        pubs = {t: node.create_publisher(WrenchStamped, t, qos)
                for t in sorted({e[1] for e in events})}
        # Wait for a subscriber on the wrist topic (the estimator's input), else on any.
        waited = [pubs[bags.TOPIC_WRIST]] if bags.TOPIC_WRIST in pubs else list(pubs.values())
        deadline = time.monotonic() + wait_subscribers
        while time.monotonic() < deadline and \
                all(p.get_subscription_count() == 0 for p in waited):
            time.sleep(0.05)
        t_bag0 = events[0][0]
        t_wall0 = time.monotonic_ns()
        for i, (t, topic, stamp_ns, v, frame) in enumerate(events):
            due = t_wall0 + int((t - t_bag0) / rate)
            delay = due - time.monotonic_ns()
            if delay > 200_000:
                time.sleep(delay / 1e9)
            # raw CDR (cdr.encode_wrench): no rclpy message conversion per sample
            pubs[topic].publish(encode_wrench(stamp_ns, frame, v.tolist()))
        if reliable:   # let subscribers acknowledge before the writers go away
            from rclpy.duration import Duration
            for p in pubs.values():
                p.wait_for_all_acked(Duration(seconds=30))
        print(f'published {len(events)} messages on {sorted(pubs)}', file=log)
        return len(events)
    finally:
        node.destroy_node()
        if own:
            rclpy.try_shutdown()
