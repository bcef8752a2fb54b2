"""Bag replay: the force_estimator node's output for a recorded bag, computed offline.

* :func:`estimate_series` - what the node publishes for a whole wrist series, under exactly
  the node's policy: the same :class:`~grinding_force_estimator.pipeline.EstimatorPipeline`,
  fed sample by sample, the bag's log times standing in for the arrival clock.
* :func:`replay_offline` - ``gfe replay BAG --out OUT``: read a bag (rosbag2 mcap/sqlite3
  directory or bare .mcap), write a new bag with its topics plus the filtered wrench.

Publishing a bag over ROS (``gfe replay --publish``) lives with the nodes
(:mod:`grinding_force_estimator.nodes.bag_player`).
"""

from pathlib import Path

import numpy as np

from grinding_force_estimator.errors import BagError, ConfigError
from grinding_force_estimator.io import atomic, bags, topics
from grinding_force_estimator.pipeline import EstimatorPipeline, PipelineConfig


def estimate_series(estimator, stamps_ns, values, frame_id='ft_sensor', config=None,
                    log_ns=None):
    """What the force_estimator node publishes for a wrist series.

    ``stamps_ns`` int64 ``[shape=(n,)]`` [ns], ``values`` ``[shape=(n, 6)]`` [N, N m],
    ``config`` a :class:`PipelineConfig` (the node's parameters; default the node's
    defaults), ``log_ns`` the arrival times [ns] (a bag's log times; None: no silence check).
    Returns ``(index, out_values, pipeline)``: ``index`` int64 ``[shape=(m,)]`` the input
    samples that get an output (their stamps and header are the input's), ``out_values``
    ``[shape=(m, 6)]`` with ``force.z`` the estimate [N], and the pipeline (its counters and
    ``reason_counts``).
    """
    config = config or PipelineConfig(sample_rate_hz=estimator.sample_rate_hz)
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2 or values.shape[1] != 6 or values.shape[0] != len(stamps_ns):
        raise ConfigError(f'values must be (n, 6) with n = len(stamps_ns), got {values.shape}')
    pipe = EstimatorPipeline(estimator, config)
    lowpass = config.passthrough == 'lowpass'
    arrivals = [None] * len(stamps_ns) if log_ns is None else \
        np.asarray(log_ns, np.int64).tolist()
    idx, out = [], []
    step = pipe.step
    for i, (s, v, a) in enumerate(zip(np.asarray(stamps_ns, np.int64).tolist(),
                                      values.tolist(), arrivals)):
        z = step(s, frame_id, v, a)
        if z is None:
            continue
        v[2] = z
        if lowpass:
            o = pipe.others
            v[0], v[1], v[3], v[4], v[5] = o
        idx.append(i)
        out.append(v)
    if not idx:
        return np.empty(0, dtype=np.int64), np.empty((0, 6)), pipe
    return np.array(idx, dtype=np.int64), np.array(out, dtype=np.float64), pipe


def replay_offline(bag, out, model_path=None, storage='mcap', overwrite=False, config=None,
                   wrench_topic=topics.WRIST, output_topic=topics.FILTERED):
    """Read ``bag``, estimate, write ``out`` with the input topics + the filtered wrench.

    The output is written under a temporary name and renamed when complete, so an error
    (:class:`BagError`, :class:`ModelFileError`, ...) never leaves a partial ``out``.
    Returns a summary dict.
    """
    from grinding_force_estimator.model_file import load_model, shipped_model_path
    out = Path(out)
    if out.exists() and not overwrite:
        raise BagError(f'output {str(out)!r} exists (use --overwrite)')
    if not out.parent.is_dir():
        raise BagError(f'output directory {str(out.parent)!r} does not exist')
    if Path(bag).resolve() == out.resolve():
        raise BagError(f'output {str(out)!r} is the input bag')
    estimator = load_model(model_path or shipped_model_path())
    config = config or PipelineConfig(sample_rate_hz=estimator.sample_rate_hz)
    data = bags.read_bag(bag, require=(wrench_topic,))
    wrist = data.series[wrench_topic]
    if len(wrist.stamps_ns) == 0:
        raise BagError(f'{str(bag)!r}: {wrench_topic} has no messages')
    idx, vals, pipe = estimate_series(estimator, wrist.stamps_ns, wrist.values,
                                      wrist.frame_id, config, wrist.log_ns)
    series = {k: v for k, v in data.series.items() if k != output_topic}
    log_ns = None if wrist.log_ns is None else np.asarray(wrist.log_ns)[idx]
    series[output_topic] = bags.WrenchSeries(
        np.asarray(wrist.stamps_ns, dtype=np.int64)[idx], vals, wrist.frame_id, log_ns=log_ns)
    metadata = data.metadata or None
    if out.suffix == '.mcap':
        with atomic.replacing(out, suffix='.mcap') as tmp:
            bags.write_bare_mcap(tmp, series, metadata=metadata)
    else:       # rosbag2 directory; bags.write_bag writes atomically itself
        bags.write_bag(out, series, metadata=metadata, storage=storage, overwrite=overwrite)
    return {'bag': str(bag), 'out': str(out), 'model': estimator.name,
            'samples': int(len(wrist.stamps_ns)), 'outputs': int(idx.size),
            'estimates': int(pipe.reason_counts['ok']),
            'dropped': int(len(wrist.stamps_ns) - idx.size),
            'reasons': dict(pipe.reason_counts), 'topics': sorted(series)}
