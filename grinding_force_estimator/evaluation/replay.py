"""Bag replay: the force_estimator node's output for a recorded bag, computed offline.

* :func:`estimate_series` - what the node publishes for a whole wrist series, under exactly
  the node's policy (:class:`~grinding_force_estimator.estimator.batch_pipeline.BatchPipeline`, the
  vectorised form of the node's :class:`~estimator.pipeline.EstimatorPipeline`;
  the bag's log times stand in for the arrival clock).
* :func:`replay_offline` - ``gfe replay BAG --out OUT``: read a bag (rosbag2 mcap/sqlite3
  directory or bare .mcap) a chunk at a time, estimate, and write a new bag with every input
  topic plus the filtered wrench as it goes, in bounded memory (the chunks overlap by one
  window inside the pipeline, so the output does not depend on the chunk size).

The stream's rate is checked against the model's before any work
(:func:`~estimator.runtime.check_rate`): a stream at another rate is refused
unless ``allow_rate_mismatch`` (then every output is the documented low-pass fallback, reason
``rate_mismatch``). Publishing a bag over ROS (``gfe replay --publish``) lives with the nodes
(:mod:`grinding_force_estimator.nodes.bag_player`).
"""

import sys
import time
from pathlib import Path

import numpy as np

from grinding_force_estimator.estimator.batch_pipeline import BatchPipeline, run
from grinding_force_estimator.errors import BagError, ConfigError, InputError
from grinding_force_estimator.io import bags, cdr, topics
from grinding_force_estimator.evaluation.metrics import Errors
from grinding_force_estimator.progress import Bar
from grinding_force_estimator.estimator.pipeline import PipelineConfig
from grinding_force_estimator.estimator.runtime import check_rate, stream_rate_hz

#: Processes for the features and the network: both cores of the machine this is measured on
#: (2: a second process computes half of every long stretch of windows; threads do not help,
#: the numpy calls per window are too small to release the interpreter for long).
DEFAULT_WORKERS = 2
#: Start the second process only for bags of at least this much signal [s] (it costs about a
#: second to start, in parallel with this one's start; it pays from about half a minute).
POOL_MIN_S = 30.0
#: Show a progress bar for bags of at least this much signal [s].
PROGRESS_MIN_S = 60.0


def estimate_series(estimator, stamps_ns, values, frame_id='ft_sensor', config=None,
                    log_ns=None):
    """What the force_estimator node publishes for a wrist series.

    ``stamps_ns`` int64 ``[shape=(n,)]`` [ns], ``values`` ``[shape=(n, 6)]`` [N, N m],
    ``frame_id`` one str or one per sample, ``config`` a :class:`PipelineConfig` (the node's
    parameters; default the node's defaults), ``log_ns`` the arrival times [ns] (a bag's log
    times; None: no silence check). Returns ``(index, out_values, pipeline)``: ``index`` int64
    ``[shape=(m,)]`` the input samples that get an output (their stamps and header are the
    input's), ``out_values`` ``[shape=(m, 6)]`` with ``force.z`` the estimate [N], and the
    :class:`BatchPipeline` (its counters and ``reason_counts``).
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2 or values.shape[1] != 6 or values.shape[0] != len(stamps_ns):
        raise ConfigError(f'values must be (n, 6) with n = len(stamps_ns), got {values.shape}')
    return run(estimator, stamps_ns, values, frame_id, config, log_ns)


def check_stream_rate(estimator, stamps_ns, source, allow=False, log=None):
    """Check a stream's rate (from its first stamps) against ``estimator``'s before any work.

    Returns the rate [Hz]. A stream at another rate raises :class:`InputError` saying the rate
    found, the rate the model needs and what would happen, unless ``allow`` (then the same is
    printed to ``log`` as a warning).
    """
    log = log or sys.stderr
    rate = stream_rate_hz(stamps_ns)
    ok, msg = check_rate(estimator, rate)
    if not ok:
        what = ('every output would be the low-pass fallback (reason rate_mismatch), '
                'never the model\'s estimate')
        if not allow:
            raise InputError(f'{source}: {msg}; {what}. Refused: pass --allow-rate-mismatch to '
                             'write the fallback anyway, or record at the model\'s rate')
        print(f'WARNING {source}: {msg}; {what} (--allow-rate-mismatch)', file=log)
    return rate


class _Pending:
    """Wrist samples fed to the pipeline and not yet output: stamps, log times, frame."""

    def __init__(self):
        self.base = 0
        self.stamps = np.empty(0, np.int64)
        self.log = np.empty(0, np.int64)

    def add(self, series):
        self.stamps = np.concatenate([self.stamps, series.stamps_ns])
        self.log = np.concatenate([self.log, series.log_times_ns])

    def take(self, idx):
        rel = idx - self.base
        st, lg = self.stamps[rel], self.log[rel]
        if idx.size:   # everything before the last output is done with
            drop = int(rel[-1]) + 1
            self.stamps, self.log = self.stamps[drop:], self.log[drop:]
            self.base += drop
        return st, lg


class _Reference:
    """The published force.z against a reference topic, streamed: the reference's force.z
    interpolated onto the output stamps (as training does); running error sums for the model's
    valid estimates, for the other outputs (the fallback, invalid estimates) and for all."""

    def __init__(self, topic):
        self.topic = topic
        self.valid, self.other, self.all = Errors(), Errors(), Errors()
        self._r = (np.empty(0, np.int64), np.empty(0))
        self._o = (np.empty(0, np.int64), np.empty(0), np.empty(0, bool))
        self._t0 = None

    def add_reference(self, series):
        st, z = self._r
        self._r = (np.concatenate([st, series.stamps_ns]),
                   np.concatenate([z, series.values[:, 2]]))

    def add_outputs(self, stamps, z, valid):
        st, oz, ov = self._o
        self._o = (np.concatenate([st, stamps]), np.concatenate([oz, z]),
                   np.concatenate([ov, valid]))
        if self._t0 is None and stamps.size:
            self._t0 = int(stamps[0])

    def score(self, final=False):
        rs, rz = self._r
        st, oz, ov = self._o
        if rs.size == 0 or st.size == 0:
            return
        n = st.size if final else int(np.searchsorted(st, rs[-1], side='right'))
        if n == 0:
            return
        ref = np.interp((st[:n] - self._t0).astype(np.float64),
                        (rs - self._t0).astype(np.float64), rz)
        e = oz[:n] - ref
        self.all.add(e)
        self.valid.add(e[ov[:n]])
        self.other.add(e[~ov[:n]])
        keep = max(0, int(np.searchsorted(rs, st[n - 1], side='right')) - 1)
        self._r = (rs[keep:], rz[keep:])
        self._o = (st[n:], oz[n:], ov[n:])

    def summary(self):
        v, o, a = self.valid.metrics(), self.other.metrics(), self.all.metrics()
        return {'topic': self.topic, 'rmse_estimates': v['rmse'], 'n_estimates': v['n'],
                'rmse_others': o['rmse'], 'n_others': o['n'],
                'rmse_outputs': a['rmse'], 'n_outputs': a['n']}


def replay_offline(bag, out, model_path=None, storage='mcap', overwrite=False, config=None,
                   wrench_topic=topics.WRIST, output_topic=topics.FILTERED,
                   reference_topic=topics.REFERENCE,
                   allow_rate_mismatch=False, workers=DEFAULT_WORKERS,
                   chunk=bags.CHUNK_MESSAGES, progress=None, log=None):
    """Read ``bag``, estimate, write ``out`` with every input topic + the filtered wrench.

    Streams in chunks of about ``chunk`` messages (bounded memory). The output is written
    under a temporary name and renamed when complete, so an error (:class:`BagError`,
    :class:`ModelFileError`, :class:`InputError` for a wrong rate, ...) never leaves a
    partial ``out``. ``progress``: show a bar on ``log`` (None: for bags of at least
    :data:`PROGRESS_MIN_S` of signal). ``reference_topic``: when the bag has it, the summary
    also gives the RMSE of the output force.z against it. Returns a summary dict (counts of
    samples, outputs, estimates and fallback outputs, the reasons, the input rate).
    """
    from grinding_force_estimator.estimator.model_file import load_model, shipped_model_path
    log = log or sys.stderr
    t_start = time.perf_counter()
    out = Path(out)
    if out.exists() and not overwrite:
        raise BagError(f'output {str(out)!r} exists (use --overwrite)')
    if not out.parent.is_dir():
        raise BagError(f'output directory {str(out.parent)!r} does not exist')
    if Path(bag).resolve() == out.resolve():
        raise BagError(f'output {str(out)!r} is the input bag')
    model_path = model_path or shipped_model_path()
    estimator = load_model(model_path)
    if workers not in (1, 2):
        raise ConfigError(f'workers={workers!r}: expected 1 (this process) or 2 (and a second '
                          'process)')
    config = config or PipelineConfig(sample_rate_hz=estimator.sample_rate_hz)
    out_storage = 'mcap-file' if out.suffix == '.mcap' else storage
    with bags.open_bag(bag, require=(wrench_topic,), wrench=(wrench_topic,),
                       options={wrench_topic: '--wrench-topic'}) as reader:
        first = next(reader.chunks([wrench_topic], max_messages=min(chunk, 20000)))
        rate = check_stream_rate(estimator, first[wrench_topic].wrenches().stamps_ns,
                                 f'{bag} topic {wrench_topic}', allow_rate_mismatch, log)
        copied = [t for t in reader.types if t != output_topic]
        n_wrist = reader.counts[wrench_topic]
        span_s = ((reader.end_ns or 0) - (reader.start_ns or 0)) / 1e9
        show = progress if progress is not None else span_s >= PROGRESS_MIN_S
        bar = Bar('replay', n_wrist, span_s / max(n_wrist, 1), log) if show else None
        pool = None
        if workers == 2 and span_s >= POOL_MIN_S and estimator.kind != 'lpf':
            from grinding_force_estimator.estimator.batch_pipeline import window_pool
            pool = window_pool(model_path)
        pipe = BatchPipeline(estimator, config, pool=pool)
        scoring = _Reference(reference_topic) if reference_topic and reference_topic != \
            wrench_topic and reader.types.get(reference_topic) == {bags.WRENCH_TYPE} else None
        pending = _Pending()
        frame = None
        done = 0
        try:
            writer = bags.BagWriter(out, out_storage, overwrite)
        except BaseException:
            if pool is not None:
                pool.shutdown(cancel_futures=True)
            raise
        with writer, _shutdown(pool):
            for t in copied:
                msgtype, text = reader.msgdefs[t]
                writer.add_topic(t, msgtype, None if _known(msgtype) else text)
            writer.add_topic(output_topic, bags.WRENCH_TYPE)
            for ch in reader.chunks(copied):
                batch = {t: (tc.log_ns, tc.payloads) for t, tc in ch.items()}
                tc = ch.get(wrench_topic)
                if tc is not None:
                    s = tc.wrenches()
                    if frame is not None and s.frame_id != frame:
                        raise BagError(f'{bag}: topic {wrench_topic!r} mixes frame_ids '
                                       f'{sorted({frame, s.frame_id})}')
                    frame = s.frame_id
                    pending.add(s)
                    idx, vals = pipe.feed(s.stamps_ns, s.values, s.frame_id, s.log_times_ns)
                    batch[output_topic] = _outputs(pending, idx, vals, frame, scoring,
                                                   pipe.last_valid)
                    done += len(s)
                if scoring is not None and reference_topic in ch:
                    scoring.add_reference(ch[reference_topic].wrenches())
                    scoring.score()
                writer.write(batch)
                if bar is not None:
                    bar.update(done)
            idx, vals = pipe.finish()
            if idx.size:
                writer.write({output_topic: _outputs(pending, idx, vals, frame, scoring,
                                                     pipe.last_valid)})
            if scoring is not None:
                scoring.score(final=True)
            if bar is not None:
                bar.update(done, final=True)
    summary = _summary(bag, out, estimator, pipe, done, rate, copied + [output_topic])
    summary['reference'] = scoring.summary() if scoring is not None else None
    summary['wall_s'] = round(time.perf_counter() - t_start, 3)
    summary['signal_s'] = round(span_s, 3)
    return summary


class _shutdown:
    """Shut a worker pool down on leaving the block (None: nothing)."""

    def __init__(self, pool):
        self.pool = pool

    def __enter__(self):
        return self.pool

    def __exit__(self, *exc):
        if self.pool is not None:
            self.pool.shutdown(cancel_futures=True)
        return False


def _known(msgtype):
    try:
        bags.msgdef(msgtype)
        return True
    except Exception:  # noqa: BLE001 - not in the Jazzy typestore: keep the bag's definition
        return False


def _outputs(pending, idx, vals, frame, scoring=None, valid=None):
    stamps, log = pending.take(idx)
    if scoring is not None:
        scoring.add_outputs(stamps, vals[:, 2], valid)
    return log, bags.Payloads(matrix=cdr.encode_wrenches(stamps, vals, frame))


def _summary(bag, out, estimator, pipe, samples, rate, topic_list):
    g = pipe.guard
    return {'bag': str(bag), 'out': str(out), 'model': estimator.name,
            'rate_hz': round(rate, 3), 'model_rate_hz': estimator.sample_rate_hz,
            'samples': int(samples), 'outputs': int(pipe.outputs),
            'estimates': int(pipe.estimates), 'invalid_estimates': int(pipe.invalid_estimates),
            'fallback': int(pipe.outputs - pipe.estimates - pipe.invalid_estimates),
            'fallback_reasons': {k: v for k, v in pipe.fallback_reasons.items() if v},
            'dropped': int(samples - g.accepted), 'nonfinite': int(g.nonfinite),
            'out_of_order': int(g.out_of_order), 'resets': int(g.resets),
            'silences': int(pipe.silences), 'reasons': dict(pipe.reason_counts),
            'topics': sorted(topic_list)}


def summary_text(s):
    """The replay summary for people (the result, for stdout): outputs split into estimates and
    fallback with the reasons counted and, with a reference topic, the RMSE of what was scored
    (the model's valid estimates apart from the other outputs). Warnings:
    :func:`summary_warnings`."""
    fb = ', '.join(f'{k} {v}' for k, v in s['fallback_reasons'].items())
    inv = s['invalid_estimates']
    lines = [f"{s['bag']} -> {s['out']}: model {s['model']}, input {s['rate_hz']:g} Hz "
             f"(model {s['model_rate_hz']:g} Hz), {s['samples']} samples, {s['outputs']} "
             f"outputs: {s['estimates']} estimates, {s['fallback']} low-pass fallback"
             + (f' ({fb})' if fb else '') + (f', {inv} invalid estimates' if inv else '')
             + f"; {s['samples'] - s['outputs']} samples without output ({s['dropped']} "
             f"dropped: {s['nonfinite']} non-finite, {s['out_of_order']} out of order)"]
    reasons = ', '.join(f'{k} {v}' for k, v in s['reasons'].items() if v)
    lines.append(f'  self-diagnosis over all samples: {reasons or "none"}; {s["resets"]} '
                 f'resets, {s["silences"]} silences; topics {", ".join(s["topics"])}')
    ref = s.get('reference')
    if ref and ref['n_outputs']:
        lines += _reference_lines(s, ref, fb)
    return '\n'.join(lines)


def _reference_lines(s, ref, fb):
    """What the RMSE against the reference scored: the model's estimates and the others."""
    head = f"  against the reference {ref['topic']}: "
    n_est, n_oth = ref['n_estimates'], ref['n_others']
    inv = s['invalid_estimates']
    others = (f"{s['fallback']} low-pass fallback, {inv} invalid estimates" if inv else
              'low-pass fallback') + (f': {fb}' if fb else '')
    if n_est == 0:
        what = (f"were the low-pass fallback ({fb}); the RMSE below is the fallback's"
                if not inv else f"were the fallback or invalid estimates ({others}); the RMSE "
                'below is theirs')
        return [head + f"no output was the model's {'valid ' if inv else ''}estimate: all "
                f'{n_oth} {what}',
                f"    RMSE {ref['rmse_outputs']:.4f} N over those {n_oth} outputs"]
    lines = [head + f"RMSE {ref['rmse_estimates']:.4f} N over the model's {n_est} valid "
             'estimates']
    if n_oth:
        lines.append(f"    RMSE {ref['rmse_others']:.4f} N over the {n_oth} other outputs "
                     f"({others}); RMSE {ref['rmse_outputs']:.4f} N over all "
                     f"{ref['n_outputs']} outputs")
    return lines


def summary_warnings(s):
    """The warnings of a replay summary (for stderr): none of the outputs is the model's."""
    fb = ', '.join(f'{k} {v}' for k, v in s['fallback_reasons'].items())
    if s['outputs'] and s['estimates'] + s['invalid_estimates'] == 0:
        return [f"WARNING: none of the {s['outputs']} outputs is the model's estimate: "
                f"every one is the low-pass fallback ({fb})"]
    return []
