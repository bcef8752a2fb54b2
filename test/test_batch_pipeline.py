"""The vectorised pipeline (replay's path) against EstimatorPipeline.step (the node's path).

For every input sample: the same output index, the same reason, the same counters, values
within 1e-12 N (a one-window network product and a batch product round differently in the
BLAS); and the output bit for bit the same whatever the chunk size, across chunk boundaries,
gaps and resets. Every input policy appears in the signal: NaN/Inf, repeated and older stamps,
gaps, jumps back, frame changes, silences on the arrival clock, a 500 Hz stretch, saturation,
a vibration outside the trained spindle range, lateral force, implausible estimates.
"""

import functools

import numpy as np
import pytest

import sim_signals
from grinding_force_estimator.estimator.batch_pipeline import BATCH, BatchPipeline, run
from grinding_force_estimator.errors import InputError
from grinding_force_estimator.estimator.model_file import load_model, shipped_model_path
from grinding_force_estimator.estimator.pipeline import EstimatorPipeline, PipelineConfig
from grinding_force_estimator.estimator.runtime import Estimator, feature_config_for

MS = 1_000_000


@functools.lru_cache(maxsize=None)
def _model(kind):
    if kind == 'lpf':
        return Estimator('lpf', feature_config_for('lpf'))
    return load_model(shipped_model_path('fused.npz' if kind == 'fused' else 'cnn_ms.npz'))


@functools.lru_cache(maxsize=None)
def _signal():
    """A simulated contact (3 N then 1.5 N) with every kind of bad input spliced in:
    ``(stamps, values, frames, arrival)``, the anomalies at known samples."""
    t = sim_signals.profile_trial(((3.0, 1.5),), seed=21, hold_s=2.5, air_s=1.5)
    n = t['stamps'].size
    stamps = t['stamps'].copy()
    values = t['wrist'].copy()
    arrival = stamps + 250_000
    frames = ['ft_sensor'] * n
    values[700, 2] = np.nan                 # non-finite: dropped
    values[701, 4] = np.inf
    stamps[900] = stamps[899]               # repeated stamp: dropped
    stamps[1200] = stamps[1199] - 3 * MS    # slightly older: dropped
    stamps[1500:] += 60 * MS                # a 60 ms gap: reset
    arrival[1500:] += 60 * MS
    arrival[2100:] += 400 * MS              # silent 0.4 s, stamps continuous: reset
    stamps[2600:] -= 1500 * MS              # a jump back by 1.5 s: reset
    k = np.arange(600)                      # 500 Hz for 0.6 s: rate mismatch, then 1 kHz
    stamps[3000:3600] = stamps[2999] + 2 * MS * (k + 1)
    stamps[3600:] = stamps[3599] + MS * (np.arange(n - 3600) + 1)
    arrival[3000:] = stamps[3000:] + 250_000 + 400 * MS
    values[4150:4165, 0] = 2500.0           # saturated fx
    values[4250:4550, 2] += 8.0 * np.sin(2 * np.pi * 90.0 * np.arange(300) / 1000.0)
    for i in range(4760, 5300):             # another sensor frame: reset, and back
        frames[i] = 'other_sensor'
    stamps[5000] = stamps[4999]             # a repeat inside it (the guard's own loop)
    return stamps, values, frames, arrival


def _reference(est, config, stamps, values, frames, arrival):
    """The node's path: EstimatorPipeline.step sample by sample."""
    pipe = EstimatorPipeline(est, config)
    idx, out, reasons = [], [], {}
    for i, (s, v, f, a) in enumerate(zip(stamps.tolist(), values.tolist(), frames,
                                         arrival.tolist())):
        before = pipe.guard.accepted
        z = pipe.step(s, f, v, a)
        if pipe.guard.accepted > before:
            reasons[i] = pipe.reason
        if z is None:
            continue
        v[2] = z
        if pipe.others_held:            # the node's rule: low-passed, or held while saturated
            v[0], v[1], v[3], v[4], v[5] = pipe.others
        idx.append(i)
        out.append(v)
    return np.array(idx, np.int64), np.array(out), reasons, pipe


def _counters(pipe):
    g = pipe.guard
    return {'guard': {k: getattr(g, k) for k in ('accepted', 'resets', 'gaps', 'jumps_back',
                                                 'frame_changes', 'nonfinite', 'out_of_order',
                                                 'missing')},
            'outputs': pipe.outputs, 'invalid': pipe.invalid, 'saturated': pipe.saturated,
            'silences': pipe.silences, 'ready': pipe.ready,
            'reasons': dict(pipe.reason_counts),
            'rate_mismatches': pipe.rate.mismatches if hasattr(pipe, 'rate')
            else pipe.rate_mismatches}


CONFIGS = {
    'defaults': {},
    'lowpass-decimation-warmup-none': {'passthrough': 'lowpass', 'decimation': 3,
                                       'warmup': 'none'},
    'invalid-estimate': {'invalid_output': 'estimate'},
    'invalid-none-implausible': {'invalid_output': 'none', 'plausibility_n': 0.3},
    'saturation-low': {'saturation_n': 4.0, 'max_gap': 0.02},
    'cutoff-tolerance-silence': {'lowpass_cutoff_hz': 2.0, 'rate_tolerance': 0.5,
                                 'max_silence': 0.3, 'passthrough': 'raw'},
}


@pytest.mark.parametrize('config', list(CONFIGS))
@pytest.mark.parametrize('kind', ['lpf', 'cnn_ms', 'fused'])
def test_equals_the_node_pipeline_sample_by_sample(kind, config):
    est = _model(kind)
    cfg = PipelineConfig(**CONFIGS[config])
    stamps, values, frames, arrival = _signal()
    r_idx, r_out, r_reasons, ref = _reference(est, cfg, stamps, values, frames, arrival)
    idx, out, pipe = run(est, stamps, values, frames, cfg, arrival, chunk=1000,
                         record_reasons=True)
    np.testing.assert_array_equal(idx, r_idx)
    np.testing.assert_allclose(out, r_out, rtol=0, atol=1e-12)
    got_idx, got_reasons = pipe.reasons()
    assert got_idx.tolist() == list(r_reasons)
    assert got_reasons.tolist() == list(r_reasons.values())
    assert _counters(pipe) == _counters(ref)
    # every policy of the signal was exercised (lpf has no window, so no warm-up and no
    # spindle check)
    g = ref.guard
    assert (g.nonfinite, g.out_of_order, g.gaps, g.jumps_back, g.frame_changes) == \
        (2, 3, 1, 1, 2)
    assert ref.silences == 1 and ref.rate.mismatches >= 1 and ref.saturated >= 15
    seen = {k for k, v in ref.reason_counts.items() if v}
    want = {'ok', 'no_contact', 'saturated', 'rate_mismatch'}
    if kind != 'lpf':
        want.add('warming_up')
    if kind != 'lpf' and config != 'saturation-low':     # there the 90 Hz part saturates
        want.add('spindle_out_of_range')
    if config == 'invalid-none-implausible' and kind != 'lpf':
        want.add('implausible')
    assert want <= seen, seen


@pytest.mark.parametrize('kind', ['cnn_ms', 'fused'])
def test_bit_for_bit_whatever_the_chunk_size(kind):
    """Chunk boundaries anywhere (one sample, a window, around a batch, around the resets)
    give the very same bytes."""
    est = _model(kind)
    cfg = PipelineConfig(passthrough='lowpass')
    stamps, values, frames, arrival = _signal()
    for n, chunks in ((stamps.size, (97, 511, 512, BATCH + 1, 1499, 2600, 4096)),
                      (1600, (1,))):        # one sample at a time: up to past the gap
        i0, o0, p0 = run(est, stamps[:n], values[:n], frames[:n], cfg, arrival[:n])
        for chunk in chunks:
            i, o, p = run(est, stamps[:n], values[:n], frames[:n], cfg, arrival[:n],
                          chunk=chunk)
            np.testing.assert_array_equal(i, i0)
            assert o.tobytes() == o0.tobytes(), chunk
            assert p.counters() == p0.counters()


def test_feeds_of_uneven_sizes_and_no_arrival_clock():
    """Chunks of varying size fed by hand, then finish(); without an arrival clock there is
    no silence check (as the node with arrival None)."""
    est = _model('fused')
    stamps, values, frames, arrival = _signal()
    cfg = PipelineConfig()
    r_idx, r_out, _, ref = _reference(est, cfg, stamps, values, frames, arrival)
    pipe = BatchPipeline(est, cfg)
    parts, s = [], 0
    for size in (3, 600, 1, 2000, 50, 10_000):
        parts.append(pipe.feed(stamps[s:s + size], values[s:s + size], frames[s:s + size],
                               arrival[s:s + size]))
        s += size
    parts.append(pipe.finish())
    np.testing.assert_array_equal(np.concatenate([p[0] for p in parts]), r_idx)
    np.testing.assert_allclose(np.concatenate([p[1] for p in parts]), r_out, atol=1e-12,
                               rtol=0)
    ref2 = EstimatorPipeline(est, cfg)
    for st, v, f in zip(stamps.tolist(), values.tolist(), frames):
        ref2.step(st, f, v)
    _, _, p2 = run(est, stamps, values, frames, cfg, None, chunk=777)
    assert p2.silences == 0 and _counters(p2) == _counters(ref2)


def test_input_is_checked():
    pipe = BatchPipeline(_model('lpf'))
    with pytest.raises(InputError, match=r'expected \(n,\) and \(n, 6\)'):
        pipe.feed(np.zeros(3, np.int64), np.zeros((3, 5)), 'f')
    with pytest.raises(InputError, match=r'arrival_ns shape \(2,\)'):
        pipe.feed(np.zeros(3, np.int64), np.zeros((3, 6)), 'f', np.zeros(2, np.int64))
    with pytest.raises(InputError, match='2 frame ids for 3 samples'):
        pipe.feed(np.zeros(3, np.int64), np.zeros((3, 6)), ['a', 'b'])


def test_the_worker_process_gives_the_same_bytes():
    """Replay's second process (half of every long stretch of windows, split at a batch
    boundary) changes nothing."""
    from grinding_force_estimator.estimator.batch_pipeline import window_pool
    stamps, values, frames, arrival = _signal()
    k = np.arange(3 * stamps.size)                # a longer stretch: the signal three times
    st = int(stamps[0]) + k.astype(np.int64) * MS
    v = values[k % stamps.size]
    cfg = PipelineConfig()
    outs = []
    for pool in (None, window_pool(shipped_model_path('fused.npz'))):
        try:
            pipe = BatchPipeline(_model('fused'), cfg, pool=pool)
            parts = [pipe.feed(st[s:s + 9000], v[s:s + 9000], 'ft_sensor')
                     for s in range(0, st.size, 9000)] + [pipe.finish()]
        finally:
            if pool is not None:
                pool.shutdown()
        outs.append((np.concatenate([p[0] for p in parts]),
                     np.concatenate([p[1] for p in parts]), pipe.counters()))
    assert pipe._t_window > 0             # the worker did compute windows
    np.testing.assert_array_equal(outs[0][0], outs[1][0])
    assert outs[0][1].tobytes() == outs[1][1].tobytes() and outs[0][2] == outs[1][2]
