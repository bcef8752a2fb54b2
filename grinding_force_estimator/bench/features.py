"""``gfe bench features``: per-window latency and batch speed of features + TDNN, and the
node's per-sample step.

* ``ours``: one window's log-mel features + TDNN in numpy (``EstimatorStream.push`` of a window
  model: ring buffer, features, network, every sample), p50/p99 over ``--calls`` calls on one
  thread; side by side in the same run, the reference a straightforward implementation would
  use: ``librosa.feature.melspectrogram`` + log + eager PyTorch TDNN on the same window.
* ``pipeline_step``: the node's whole ``EstimatorPipeline.step`` (input guard, rate and
  saturation checks, the stream, self-diagnosis, output policy) with ``--model`` (default:
  the shipped default, the fused model the node loads). The fused estimator computes one MS
  estimate per hop, its work spread over ``ms_delay + 1`` samples
  (``EstimatorStream._scheduled``), so this is what the node pays per sample;
  ``pipeline_step_window_model`` is the same step with a window model (the same network, an
  estimate of every window: what a ``cnn_ms`` model costs the node).
* Batch: per-sample estimates of a window model (a window ending at every sample, as training
  and evaluation compute them) over ``--seconds`` of 1 kHz signal with
  ``Estimator.estimate_signal``, as times real time.

The load average is printed with the numbers: the machine is shared and every figure depends
on it.
"""

import os
import time

import numpy as np

HELP = 'per-window features+TDNN latency vs librosa+PyTorch, and batch x real time'


def add_arguments(parser):
    parser.add_argument('--calls', type=int, default=10000, help='calls per latency run')
    parser.add_argument('--seconds', type=float, default=60.0,
                        help='signal length of the batch run [s]')
    parser.add_argument('--model', help='model file (default: the shipped default model, '
                        'the fused one the node loads)')


def _percentiles(samples_ns):
    us = np.asarray(samples_ns, dtype=np.float64) / 1e3
    return {'p50_us': float(np.percentile(us, 50)), 'p99_us': float(np.percentile(us, 99)),
            'mean_us': float(us.mean())}


#: Windows after a (re)start that compute every frame (StreamingWindow: (9 - 1) * 32).
STEADY_AFTER = 224


def step_latencies(est, signal, calls, skip=0):
    """``EstimatorPipeline.step`` times [ns] ``[shape=(calls,)]`` from the first full window
    on (plus ``skip`` samples), on the wrench samples ``(0.01, 0.02, signal[i], 0, 0, 0)`` at
    1 kHz with an arrival clock (the node's call), default settings. ``signal`` needs
    ``window - 1 + skip + calls`` samples (it is repeated when shorter)."""
    from grinding_force_estimator.estimator.pipeline import EstimatorPipeline
    pipe = EstimatorPipeline(est)
    first = est.feature_config.window - 1 + skip
    n = first + calls
    values = [(0.01, 0.02, float(v), 0.0, 0.0, 0.0) for v in np.resize(signal, n)]
    period = int(round(1e9 / est.sample_rate_hz))
    clock = time.perf_counter_ns
    out = np.empty(calls, dtype=np.int64)
    step = pipe.step
    for i, v in enumerate(values):
        t0 = clock()
        step(1_000_000_000 + i * period, 'ft_sensor', v, t0)
        if i >= first:
            out[i - first] = clock() - t0
    return out


def run(args):
    os.environ.setdefault('OMP_NUM_THREADS', '1')
    import torch
    torch.set_num_threads(1)
    from grinding_force_estimator.estimator import model_file
    from grinding_force_estimator.errors import ConfigError
    from grinding_force_estimator.estimator.runtime import Estimator
    from grinding_force_estimator.training.network import build_estimator, network_of

    if args.calls < 100 or args.seconds < 1:
        raise ConfigError(f'--calls={args.calls} (>= 100) / --seconds={args.seconds} (>= 1)')
    est = model_file.load_model(args.model or model_file.shipped_model_path())
    # the window model of the same network: per window, every sample
    if est.kind == 'fused':
        window_model = Estimator('cnn_ms', est.feature_config, est.weights, est.normalisation,
                                 arch=est.arch, meta={'name': f'{est.name} (cnn_ms)'})
    elif est.kind == 'lpf':         # no network: an untrained TDNN (the same cost)
        window_model = build_estimator('cnn_ms')
    else:
        window_model = est
    cfg = est.feature_config
    rng = np.random.default_rng(0)
    n = args.calls + cfg.window
    t = np.arange(n) / cfg.sample_rate_hz
    signal = 2.0 + 0.8 * np.sin(2 * np.pi * 230 * t) + 0.05 * rng.normal(size=n)

    # ours: one window's features + network, the per-sample path of a window model
    stream = window_model.stream()
    for v in signal[:cfg.window - 1]:
        stream.push(v)
    ours = np.empty(args.calls, dtype=np.int64)
    clock = time.perf_counter_ns
    for i, v in enumerate(signal[cfg.window - 1:cfg.window - 1 + args.calls]):
        t0 = clock()
        stream.push(v)
        ours[i] = clock() - t0

    # the node's whole per-sample step (guard, rate, saturation, stream, validity, output):
    # in steady state, after the first (interior frames - 1) * hop = 224 windows after a
    # (re)start, which compute all 17 frames (the transient, timed on its own)
    steps = step_latencies(est, signal, args.calls, skip=STEADY_AFTER)
    transient = step_latencies(est, signal, STEADY_AFTER)
    window_steps = step_latencies(window_model, signal, args.calls, skip=STEADY_AFTER)

    # reference: librosa + eager torch on the same windows
    import librosa
    net = network_of(window_model)
    norm = getattr(window_model, 'normalisation', None)
    mean = torch.tensor(np.asarray(norm.input_mean), dtype=torch.float32) if norm else 0.0
    std = torch.tensor(np.asarray(norm.input_std), dtype=torch.float32) if norm else 1.0
    keep = cfg.kept_bands
    ref = np.empty(args.calls, dtype=np.int64)
    windows = np.lib.stride_tricks.sliding_window_view(signal, cfg.window)
    with torch.no_grad():
        for i in range(args.calls):
            w = windows[i]
            t0 = clock()
            mel = librosa.feature.melspectrogram(
                y=w, sr=int(cfg.sample_rate_hz), n_fft=cfg.frame, hop_length=cfg.hop,
                n_mels=cfg.n_mels, htk=True, center=cfg.center, pad_mode=cfg.pad_mode,
                power=cfg.power, fmin=cfg.fmin_hz, fmax=cfg.fmax_hz, norm=cfg.mel_norm)
            x = torch.from_numpy(np.log(mel[keep].T + cfg.log_floor).astype(np.float32))
            float(net(((x - mean) / std)[None])[0, 0])
            ref[i] = clock() - t0

    # batch: per-sample estimates over a long signal
    nb = int(args.seconds * cfg.sample_rate_hz)
    tb = np.arange(nb) / cfg.sample_rate_hz
    long_signal = 2.0 + np.sin(2 * np.pi * (150 + 50 * np.sin(tb)) * tb) + \
        0.05 * rng.normal(size=nb)
    load_before = os.getloadavg()
    batch = {}
    for workers in (1, 2):      # one thread (the default) and both cores, side by side
        t0 = time.perf_counter()
        estimates = window_model.estimate_signal(long_signal, workers=workers)
        wall = time.perf_counter() - t0
        batch[workers] = {'seconds_of_signal': args.seconds, 'estimates': int(estimates.size),
                          'wall_s': wall, 'x_real_time': args.seconds / wall,
                          'threads': workers}

    per = {'ours': _percentiles(ours), 'pipeline_step': _percentiles(steps),
           'pipeline_step_after_reset': _percentiles(transient),
           'pipeline_step_window_model': _percentiles(window_steps),
           'reference_librosa_torch': _percentiles(ref)}
    result = {
        'model': est.name, 'kind': est.kind, 'window_model': window_model.name,
        'calls': args.calls, 'threads': 1,
        'per_window': per,
        'speedup_p50': per['reference_librosa_torch']['p50_us'] / per['ours']['p50_us'],
        'speedup_p99': per['reference_librosa_torch']['p99_us'] / per['ours']['p99_us'],
        'batch': batch[1],
        'batch_2_threads': batch[2],
        # the machine is shared: the 1, 5, 15 min load averages when the batch run started
        'load_average': list(load_before),
    }
    result['targets'] = {
        'speedup_p50_at_least_10x': result['speedup_p50'] >= 10,
        'ours_p99_at_most_100us': per['ours']['p99_us'] <= 100,
        'step_p50_at_most_25us': per['pipeline_step']['p50_us'] <= 25,
        'step_p99_at_most_60us': per['pipeline_step']['p99_us'] <= 60,
        'batch_at_least_50x_real_time': max(batch[1]['x_real_time'],
                                            batch[2]['x_real_time']) >= 50,
    }
    print(f'model {est.name!r} ({est.kind}); per window and per step: '
          f'{window_model.name!r}')
    print(f'{"per window (one thread)":34s} {"p50 [us]":>10s} {"p99 [us]":>10s}')
    for name, p in per.items():
        print(f'{name:34s} {p["p50_us"]:10.1f} {p["p99_us"]:10.1f}')
    print(f'speed-up p50 {result["speedup_p50"]:.1f}x, p99 {result["speedup_p99"]:.1f}x')
    for workers, b in batch.items():
        print(f'batch ({workers} thread{"s" if workers > 1 else ""}): {args.seconds:.0f} s of '
              f'signal, {b["estimates"]} estimates in {b["wall_s"]:.2f} s = '
              f'{b["x_real_time"]:.1f}x real time')
    print('load average (1, 5, 15 min): ' + ', '.join(f'{v:.2f}' for v in load_before))
    for k, v in result['targets'].items():
        print(f'  target {k}: {"met" if v else "NOT met"}')
    return result
