"""Models: the paper's TDNN and baselines, one estimator interface, and the model file format.

Model kinds (``KINDS``) and the features they see:

=============  =====================================  ==========================================
kind           input (``FeatureConfig``)              network
=============  =====================================  ==========================================
``lpf``        raw force samples                      first-order low-pass, 5 Hz (no weights)
``fnn``        raw window, 256 samples at 2 ms        FC 50, FC 50, FC 1
``cnn``        raw window, 256 samples at 2 ms        Conv1d stack on the raw force, FC 30-30-1
``fnn_ms``     log mel, 17 x 45 flattened (765)       FC 50, FC 50, FC 1
``cnn_ms``     log mel, 17 x 45                       TDNN (the paper's table), 5,021 parameters
``cnn_stft``   log linear STFT, 17 x 87               TDNN
``cnn_mfcc``   MFCC, 17 x 20                          TDNN
``cnn_ms_all`` log mel, bands 1-50, 17 x 50           TDNN
=============  =====================================  ==========================================

The TDNN (paper): input 17 time steps x 45 mel channels; Conv1d k=3 -> 20 channels (15 long);
AvgPool 2/2 -> 7; Conv1d k=2 -> 10 channels (6 long); AvgPool 2/2 -> 3; flatten 30; FC 30;
FC 30; FC 1; ReLU after every hidden layer.

Training uses the torch modules; serving uses :class:`Estimator`, a numpy re-implementation of
the same layers (tested equal to torch), so the 1 kHz node needs no torch call per sample.

Model file: ``torch.save`` of a dict holding only tensors, strings and ints
``{'format': 'grinding_force_estimator.model', 'format_version': 1, 'meta': <JSON str>,
'state': {name: tensor}}``, loaded with ``torch.load(weights_only=True)`` so a pickle payload
can never run. ``meta`` carries the kind, the architecture sizes, the full feature config, the
input and label normalisation and the training metadata.
"""

import dataclasses
import functools
import json
import math
import os
import threading
import zipfile
from pathlib import Path

import numpy as np

from grinding_force_estimator.errors import ConfigError, InputError, ModelFileError
from grinding_force_estimator.fusion import BiasObserver, FusionConfig, config_from_training
from grinding_force_estimator.features import (FeatureConfig, StreamingWindow, _as_windows,
                                               _features, _matmul, features_of_signal)

FORMAT = 'grinding_force_estimator.model'
FORMAT_VERSION = 1
KINDS = ('lpf', 'fnn', 'cnn', 'fnn_ms', 'cnn_ms', 'cnn_stft', 'cnn_mfcc', 'cnn_ms_all',
         'fused')
#: Kinds that are neural networks (have weights).
NETWORK_KINDS = KINDS[1:]
#: Kinds whose estimate depends on the whole history, not only on the last window.
STATEFUL_KINDS = ('lpf', 'fused')


def feature_config_for(kind, **overrides):
    """The :class:`FeatureConfig` a model kind uses (the paper's settings unless overridden)."""
    if kind not in KINDS:
        raise ConfigError(f'unknown model kind {kind!r}; expected one of {KINDS}')
    base = {'lpf': {'representation': 'raw', 'raw_decimation': 1},
            'fnn': {'representation': 'raw'}, 'cnn': {'representation': 'raw'},
            'fnn_ms': {}, 'cnn_ms': {}, 'fused': {},
            'cnn_stft': {'representation': 'stft'}, 'cnn_mfcc': {'representation': 'mfcc'},
            'cnn_ms_all': {'drop_low': 0}}[kind]
    base.update(overrides)
    return FeatureConfig(**base)


# ----- the first-order low-pass baseline --------------------------------------------------
class LowPassFilter:
    """First-order low-pass, the conventional F/T filter (and the paper's 5 Hz baseline).

    Discrete form (exact zero-order-hold pole): ``y[n] = a y[n-1] + (1 - a) x[n]`` with
    ``a = exp(-2 pi fc / fs)``; seeded with the first sample (``y[0] = x[0]``).
    ``cutoff_hz`` [Hz], ``sample_rate_hz`` [Hz].
    """

    def __init__(self, cutoff_hz=5.0, sample_rate_hz=1000.0):
        for name, value in (('cutoff_hz', cutoff_hz), ('sample_rate_hz', sample_rate_hz)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f'LowPassFilter {name}={value!r}: must be a finite number > 0')
        if cutoff_hz >= sample_rate_hz / 2:
            raise ConfigError(f'LowPassFilter cutoff_hz={cutoff_hz!r}: must be below Nyquist '
                              f'({sample_rate_hz / 2} Hz)')
        self.cutoff_hz = float(cutoff_hz)
        self.sample_rate_hz = float(sample_rate_hz)
        self.a = math.exp(-2.0 * math.pi * cutoff_hz / sample_rate_hz)
        self.b = 1.0 - self.a
        self.y = None

    def reset(self):
        """Forget the state; the next sample seeds the filter."""
        self.y = None

    def update(self, x):
        """Filter one sample [N]; returns the output [N]. Refuses non-finite samples."""
        x = float(x)
        if not math.isfinite(x):
            raise InputError(f'non-finite sample {x!r} refused by LowPassFilter')
        self.y = x if self.y is None else self.a * self.y + self.b * x
        return self.y

    def filter(self, x, axis=-1):
        """Filter a whole signal ``x`` along ``axis`` (seeded with its first sample)."""
        from scipy.signal import lfilter, lfiltic
        x = np.asarray(x, dtype=np.float64)
        if not np.isfinite(x).all():
            raise InputError('signal contains non-finite samples (NaN or Inf)')
        x = np.moveaxis(x, axis, -1)
        first = x[..., :1]
        y = lfilter([self.b], [1.0, -self.a], x - first, axis=-1) + first
        return np.moveaxis(y, -1, axis)


# ----- torch modules (training) -----------------------------------------------------------
def _torch():
    import torch
    return torch


def default_arch(kind, feature_shape):
    """Architecture sizes for ``kind`` given the per-window feature shape."""
    if kind in ('fnn', 'fnn_ms'):
        return {'type': 'fnn', 'n_in': int(np.prod(feature_shape)), 'hidden': [50, 50]}
    if kind == 'cnn':
        return {'type': 'raw_cnn', 'length': int(feature_shape[0]),
                'conv': [[8, 9, 2], [16, 5, 2]], 'pool': 2, 'hidden': [30, 30]}
    if kind in ('cnn_ms', 'cnn_stft', 'cnn_mfcc', 'cnn_ms_all', 'fused'):
        return {'type': 'tdnn', 'steps': int(feature_shape[0]), 'n_in': int(feature_shape[1]),
                'conv': [[20, 3, 1], [10, 2, 1]], 'pool': 2, 'hidden': [30, 30]}
    raise ConfigError(f'model kind {kind!r} has no network architecture')


def build_network(arch):
    """A ``torch.nn.Sequential`` for ``arch``; input ``[shape=(B,) + feature_shape]``.

    Layers are limited to Permute/Unsqueeze/Conv1d/AvgPool1d/ReLU/Flatten/Linear so that
    :class:`Estimator` can evaluate them in numpy.
    """
    torch = _torch()
    nn = torch.nn

    class Permute(nn.Module):
        """(B, T, C) -> (B, C, T): time-major features to Conv1d layout."""

        def forward(self, x):
            return x.transpose(1, 2)

    class Unsqueeze(nn.Module):
        """(B, L) -> (B, 1, L): a raw signal as one Conv1d channel."""

        def forward(self, x):
            return x.unsqueeze(1)

    layers = []
    t = arch.get('type')
    if t == 'fnn':
        layers.append(nn.Flatten())
        n = arch['n_in']
    elif t in ('tdnn', 'raw_cnn'):
        if t == 'tdnn':
            layers.append(Permute())
            channels, length = arch['n_in'], arch['steps']
        else:
            layers.append(Unsqueeze())
            channels, length = 1, arch['length']
        for out, k, stride in arch['conv']:
            layers += [nn.Conv1d(channels, out, k, stride), nn.ReLU(),
                       nn.AvgPool1d(arch['pool'], arch['pool'])]
            channels = out
            length = ((length - k) // stride + 1) // arch['pool']
            if length < 1:
                raise ConfigError(f'architecture {arch} leaves no time steps')
        layers.append(nn.Flatten())
        n = channels * length
    else:
        raise ConfigError(f'unknown architecture type {t!r}')
    for h in arch['hidden']:
        layers += [nn.Linear(n, h), nn.ReLU()]
        n = h
    layers.append(nn.Linear(n, 1))
    return nn.Sequential(*layers)


def count_parameters(network):
    """Number of trainable parameters of a torch module."""
    return sum(p.numel() for p in network.parameters() if p.requires_grad)


# ----- numpy inference ---------------------------------------------------------------------
def _numpy_layers(network):
    """Translate a :func:`build_network` Sequential into a list of numpy ops."""
    ops = []
    for layer in network:
        name = type(layer).__name__
        if name == 'Permute':
            ops.append(('permute',))          # numpy path keeps (B, T, C); nothing to do
        elif name == 'Unsqueeze':
            ops.append(('unsqueeze',))
        elif name == 'Conv1d':
            w = layer.weight.detach().double().numpy()          # (O, C, K)
            o, c, k = w.shape
            wmat = np.ascontiguousarray(w.transpose(2, 1, 0).reshape(k * c, o))
            ops.append(('conv', wmat, layer.bias.detach().double().numpy(), k,
                        layer.stride[0]))
        elif name == 'AvgPool1d':
            ops.append(('pool', layer.kernel_size[0] if isinstance(layer.kernel_size, tuple)
                        else layer.kernel_size))
        elif name == 'ReLU':
            ops.append(('relu',))
        elif name == 'Flatten':
            ops.append(('flatten',))
        elif name == 'Linear':
            ops.append(('linear', np.ascontiguousarray(layer.weight.detach().double().numpy().T),
                        layer.bias.detach().double().numpy()))
        else:
            raise ModelFileError(f'layer {name} has no numpy implementation')
    return ops


def _compile_ops(ops, normalisation, feature_shape):
    """Fold the input/label normalisation and the average pools into the weighted layers.

    The result computes exactly the same function with fewer numpy calls (the 1 kHz path):
    normalisation -> first weighted layer, ``pool`` + ``conv`` -> one strided conv,
    ``pool`` + ``flatten`` + ``linear`` -> a time-major flatten and one linear layer,
    label scaling -> the last linear layer. Shapes are traced from ``feature_shape``.
    """
    channels = feature_shape[-1] if len(feature_shape) > 1 else 1
    mean = np.broadcast_to(np.asarray(normalisation.input_mean, dtype=np.float64),
                           (channels,)).copy()
    scale = np.broadcast_to(1.0 / np.asarray(normalisation.input_std, dtype=np.float64),
                            (channels,)).copy()
    out, folded, i = [], False, 0
    # shape tracking in the numpy layout: (T, C) time-major or (N,) flat
    shape = tuple(feature_shape) if len(feature_shape) > 1 else (feature_shape[0],)
    time_major = False
    while i < len(ops):
        op = ops[i]
        kind = op[0]
        if kind in ('conv', 'linear') and not folded:
            rows = np.arange(op[1].shape[0]) % channels
            w = op[1] * scale[rows][:, None]
            b = op[2] - (mean[rows] * scale[rows]) @ op[1]
            op = (kind, w, b) + tuple(op[3:])
            folded = True
        if kind == 'permute':
            time_major = True
            i += 1
            continue
        if kind == 'unsqueeze':
            out.append(op)
            shape, time_major = (shape[0], 1), True
            i += 1
            continue
        if kind == 'pool' and i + 1 < len(ops) and ops[i + 1][0] == 'conv':
            p = op[1]
            _, wmat, bias, k, stride = ops[i + 1]
            c = wmat.shape[0] // k
            w_new = np.zeros((k * p * c, wmat.shape[1]))
            for j in range(k):
                for q in range(p):
                    w_new[(p * j + q) * c:(p * j + q + 1) * c] = wmat[j * c:(j + 1) * c] / p
            t_pooled = shape[0] // p
            shape = ((t_pooled - k) // stride + 1, wmat.shape[1])
            out.append(('conv', w_new, bias, k * p, stride * p))
            i += 2
            continue
        if kind == 'pool' and i + 2 < len(ops) and ops[i + 1][0] == 'flatten' \
                and ops[i + 2][0] == 'linear' and time_major:
            p = op[1]
            t_out, c = shape[0] // p, shape[1]
            wt, bias = ops[i + 2][1], ops[i + 2][2]
            w_new = np.empty((t_out * p * c, wt.shape[1]))
            for tz in range(t_out * p):
                for ch in range(c):
                    w_new[tz * c + ch] = wt[ch * t_out + tz // p] / p
            out.append(('flatten_tm', t_out * p))
            out.append(('linear', w_new, bias))
            shape, time_major = (wt.shape[1],), False
            i += 3
            continue
        if kind == 'conv':
            _, wmat, bias, k, stride = op
            shape = ((shape[0] - k) // stride + 1, wmat.shape[1])
        elif kind == 'pool':
            shape = (shape[0] // op[1], shape[1])
        elif kind == 'flatten':
            shape = (int(np.prod(shape)),)
            op = ('flatten',) if time_major else ('flatten_tm', None)
            time_major = False
        elif kind == 'linear':
            shape = (op[1].shape[1],)
        out.append(op)
        i += 1
    # label scaling into the last linear layer
    last = out[-1]
    out[-1] = ('linear', last[1] * normalisation.label_std,
               last[2] * normalisation.label_std + normalisation.label_mean)
    return _Ops([(op[0],) + tuple(np.ascontiguousarray(a) if isinstance(a, np.ndarray) else a
                                  for a in op[1:]) for op in out], feature_shape)


class _Ops(list):
    """Compiled ops (a list, see :func:`_compile_ops`) plus their one-window runner."""

    def __init__(self, ops, feature_shape):
        super().__init__(ops)
        self.feature_shape = tuple(feature_shape)
        self.single = _SingleRunner.build(self, self.feature_shape)


def _run_numpy(ops, x):
    """Evaluate compiled ``ops`` on ``x`` ``[shape=(B,) + feature_shape]`` -> ``(B,)``.

    One window (``B == 1``, the node's path) runs through the ops' :class:`_SingleRunner`
    when they have one; batches run every conv as one matrix product over the whole batch.
    """
    single = getattr(ops, 'single', None)
    if single is not None and x.shape[0] == 1 and x.shape[1:] == ops.feature_shape:
        return single(x[0])
    for op in ops:
        kind = op[0]
        if kind == 'conv':
            x = _conv_batch(np.ascontiguousarray(x), *op[1:])
        elif kind == 'relu':
            np.maximum(x, 0.0, out=x)
        elif kind == 'linear':
            x = _matmul(x, op[1], np.empty((x.shape[0], op[1].shape[1]), x.dtype))
            x += op[2]
        elif kind == 'unsqueeze':
            x = x[:, :, None]
        elif kind == 'flatten_tm':
            if op[1] is not None:
                x = x[:, :op[1]]
            x = x.reshape(x.shape[0], -1)
        elif kind == 'flatten':       # channel-major flatten of a time-major array
            x = x.transpose(0, 2, 1).reshape(x.shape[0], -1)
        elif kind == 'pool':
            p = op[1]
            b, t, c = x.shape
            x = x[:, :(t // p) * p].reshape(b, t // p, p, c).mean(axis=2)
    return x[:, 0]


def _conv_batch(x, wmat, bias, k, stride):
    """Conv1d of time-major ``x`` ``[shape=(B, T, C)]`` (contiguous) -> ``(B, t_out, O)``.

    When ``stride`` divides ``T`` the batch is one sequence of ``B T`` steps and the conv is
    one matrix product over it (the few outputs that straddle two windows are computed and
    dropped); otherwise the im2col columns are copied per window first.
    """
    b, t, c = x.shape
    t_out = (t - k) // stride + 1
    e = x.itemsize        # explicit strides: size-1 axes may carry any stride
    if t % stride == 0:
        rows = (b * t - k) // stride + 1
        cols = np.ndarray((rows, k * c), x.dtype, x, 0, (c * e * stride, e))
        y = np.empty((b * t // stride, wmat.shape[1]), x.dtype)
        _matmul(cols, wmat, y[:rows])
        y = y.reshape(b, t // stride, -1)[:, :t_out]
    else:
        cols = np.ndarray((b, t_out, k * c), x.dtype, x, 0, (t * c * e, c * e * stride, e))
        cols = cols.reshape(b * t_out, k * c)
        y = _matmul(cols, wmat, np.empty((b * t_out, wmat.shape[1]), x.dtype))
        y = y.reshape(b, t_out, -1)
    y += bias
    return y


_ZERO = np.zeros(())     # a 0-d zero: the cheapest second operand of the ReLU's maximum


class _SingleRunner:
    """The compiled ops for one window with preallocated buffers (the 1 kHz path).

    Every activation lives in a buffer with a trailing constant 1 (a column of ones for
    time-major activations ``[shape=(T, C + 1)]``, one element for flat ones), and every
    weight matrix carries its bias in the matching row, so a conv or linear layer is one
    ``matmul`` into the next buffer and a ReLU one in-place ``maximum``; im2col columns are
    fixed strided views of those buffers. About ten numpy calls for the TDNN. Buffers are per
    thread. :meth:`build` returns None for op sequences it does not cover (the batch path
    then serves them).
    """

    def __init__(self, plan, in_layout, feature_shape, dtype=np.float64):
        self._plan = plan            # [(kind, arrays...)] from build()
        self._in_layout = in_layout
        self._feature_shape = tuple(feature_shape)
        self._dtype = dtype
        self._local = threading.local()

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k != '_local'}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._local = threading.local()

    @classmethod
    def build(cls, ops, feature_shape):
        dtype = np.float64
        if len(feature_shape) == 2:
            layout = ('tm', feature_shape[0], feature_shape[1])      # (T, C), ones column
        elif len(feature_shape) == 1:
            layout = ('flat', feature_shape[0], None)
        else:
            return None
        in_layout, plan = layout, []
        for i, op in enumerate(ops):
            kind = op[0]
            last = i == len(ops) - 1
            if kind == 'relu':
                plan.append(('relu',))
            elif kind == 'unsqueeze' and layout[0] == 'flat' and not plan:
                layout = in_layout = ('tm', layout[1], 1)
            elif kind == 'conv' and layout[0] == 'tm':
                _, wmat, bias, k, stride = op
                t, c = layout[1], layout[2]
                o = wmat.shape[1]
                w = np.zeros((k * (c + 1), o), dtype)
                for j in range(k):
                    w[j * (c + 1):j * (c + 1) + c] = wmat[j * c:(j + 1) * c]
                w[c] = bias
                t_out = (t - k) // stride + 1
                plan.append(('conv', w, t_out, k, stride, c + 1))
                layout = ('tm', t_out, o)
            elif kind in ('flatten_tm', 'flatten') and layout[0] == 'tm':
                t, c = layout[1], layout[2]
                keep = op[1] if kind == 'flatten_tm' and op[1] is not None else t
                layout = ('flat_from_tm', keep, c, kind == 'flatten', t)
            elif kind == 'flatten_tm' and layout[0] == 'flat':
                pass
            elif kind == 'linear':
                wmat, bias = op[1], op[2]
                n_in, o = wmat.shape
                if (layout[0] == 'flat' and layout[1] != n_in) or \
                        (layout[0] != 'flat' and layout[1] * layout[2] != n_in):
                    return None
                if layout[0] == 'flat':
                    w = np.vstack([wmat, bias[None]])
                    rows = None
                else:
                    _, keep, c, channel_major, t = layout
                    w = np.zeros((keep * (c + 1), o), dtype)
                    for tz in range(keep):
                        src = np.arange(c) * t + tz if channel_major else tz * c + np.arange(c)
                        w[tz * (c + 1):tz * (c + 1) + c] = wmat[src]
                    w[c] = bias
                    rows = keep
                plan.append(('linear', np.ascontiguousarray(w), rows, last))
                layout = ('flat', o, None)
            else:
                return None
        if not plan or plan[-1][0] != 'linear' or not plan[-1][3] or layout[1] != 1:
            return None
        return cls(plan, in_layout, feature_shape, dtype)

    def _steps(self):
        """Per thread: the input view to copy into, the calls (partials), the last layer."""
        steps = getattr(self._local, 'steps', None)
        if steps is not None:
            return steps
        lay = self._in_layout
        if lay[0] == 'tm':
            buf = np.ones((lay[1], lay[2] + 1), self._dtype)
            # the features' own shape: (T, C), or (T,) for a raw signal made one channel
            target = buf[:, :lay[2]] if len(self._feature_shape) == 2 else buf[:, 0]
        else:
            buf = np.ones(lay[1] + 1, self._dtype)
            target = buf[:lay[1]]
        calls = []
        e = np.dtype(self._dtype).itemsize
        final = None
        for item in self._plan:
            kind = item[0]
            if kind == 'relu':
                calls.append(functools.partial(np.maximum, buf, _ZERO, out=buf))
            elif kind == 'conv':
                _, w, t_out, k, stride, width = item
                cols = np.ndarray((t_out, k * width), self._dtype, buf, 0,
                                  (stride * width * e, e))
                nxt = np.ones((t_out, w.shape[1] + 1), self._dtype)
                calls.append(functools.partial(np.matmul, cols, w, out=nxt[:, :w.shape[1]]))
                buf = nxt
            elif kind == 'linear':
                # W^T v with np.dot: the fastest small product here, and its output (a
                # contiguous prefix of the next ones-padded vector) is allowed
                _, w, rows, last = item
                vec = buf if rows is None else buf[:rows].reshape(-1)
                wt = np.ascontiguousarray(w.T)
                if last:
                    final = (wt, vec)
                    break
                nxt = np.ones(w.shape[1] + 1, self._dtype)
                calls.append(functools.partial(np.dot, wt, vec, out=nxt[:w.shape[1]]))
                buf = nxt
        steps = (target, tuple(calls), final)
        self._local.steps = steps
        return steps

    def __call__(self, x):
        """Network output ``[shape=(1,)]`` for one window's features ``x`` (feature_shape)."""
        try:
            target, calls, (wt, vec) = self._local.steps
        except AttributeError:
            target, calls, (wt, vec) = self._steps()
        np.copyto(target, x)
        for call in calls:
            call()
        return np.dot(wt, vec)


# ----- the estimator interface ------------------------------------------------------------
@dataclasses.dataclass
class Normalisation:
    """Input and label normalisation, fitted on training data only.

    ``input_mean``/``input_std``: per feature channel (last axis) or a scalar for raw force;
    labels: ``y = label_mean + label_std * network_output`` [N].
    """

    input_mean: list
    input_std: list
    label_mean: float = 0.0
    label_std: float = 1.0

    def __post_init__(self):
        for name in ('input_mean', 'input_std'):
            arr = np.asarray(getattr(self, name), dtype=np.float64)
            if arr.size == 0 or not np.isfinite(arr).all():
                raise ModelFileError(f'normalisation {name} must be finite and non-empty')
        if not np.all(np.asarray(self.input_std, dtype=np.float64) > 0):
            raise ModelFileError('normalisation input_std must be > 0')
        if not (math.isfinite(self.label_mean) and math.isfinite(self.label_std)
                and self.label_std > 0):
            raise ModelFileError(f'label normalisation ({self.label_mean}, {self.label_std}) '
                                 'must be finite with std > 0')


class Estimator:
    """One interface for every model kind, batch and single window.

    * :meth:`estimate_windows` ``[shape=(..., window)]`` -> ``[shape=(...)]`` [N]
    * :meth:`estimate_window` one window -> float [N]
    * :meth:`estimate_signal` a 1-D signal -> one estimate per sample from sample
      ``warmup_samples`` on ``[shape=(n - warmup_samples,)]``
    * :meth:`stream` a stateful online object fed one sample at a time (the node's path);
      it gives exactly what :meth:`estimate_signal` gives on the same signal.

    Input is the wrist ``force.z`` [N] at ``feature_config.sample_rate_hz``.
    """

    def __init__(self, kind, feature_config, network=None, normalisation=None, meta=None,
                 lpf_cutoff_hz=5.0, fusion=None):
        if kind not in KINDS:
            raise ConfigError(f'unknown model kind {kind!r}; expected one of {KINDS}')
        self.kind = kind
        if kind == 'fused':
            self.fusion = fusion if fusion is not None else FusionConfig(
                sample_rate_hz=feature_config.sample_rate_hz)
            lpf_cutoff_hz = self.fusion.lpf_cutoff_hz
        self.feature_config = feature_config
        self.meta = dict(meta or {})
        self.name = self.meta.get('name', kind)
        self.network = network
        self.lpf_cutoff_hz = float(lpf_cutoff_hz)
        LowPassFilter(lpf_cutoff_hz, feature_config.sample_rate_hz)  # validates
        if kind == 'lpf':
            self._ops = None
        else:
            if network is None or normalisation is None:
                raise ConfigError(f'model kind {kind!r} needs a network and a normalisation')
            self.normalisation = normalisation
            width = feature_config.shape[-1] if len(feature_config.shape) > 1 else 1
            n_mean = np.size(normalisation.input_mean)
            if n_mean not in (1, width) or np.size(normalisation.input_std) != n_mean:
                raise ModelFileError(f'normalisation has {n_mean} channels; the features '
                                     f'have {width}')
            self._ops = _compile_ops(_numpy_layers(network), normalisation,
                                     feature_config.shape)

    # -- properties
    @property
    def window(self):
        """Samples an estimate needs (1 for the low-pass and the fused estimator)."""
        return 1 if self.kind in STATEFUL_KINDS else self.feature_config.window

    @property
    def warmup_samples(self):
        """Samples before the first estimate of :meth:`estimate_signal`/:meth:`stream`."""
        return self.window - 1

    # -- batch
    def predict_features(self, feats):
        """Network output [N] for precomputed features ``[shape=(B,) + feature shape]``."""
        if self._ops is None:
            raise ConfigError('the low-pass baseline takes force samples, not features')
        return _run_numpy(self._ops, np.ascontiguousarray(feats, dtype=np.float64))

    def estimate_windows(self, windows):
        """Estimates [N] for windows ``[shape=(..., window)]`` of wrist force.z [N].

        The low-pass runs over each window seeded with its first sample and returns the last
        output (a 512-sample window is 16 time constants at 5 Hz).
        """
        if self.kind == 'fused':
            raise ConfigError('the fused estimator depends on the history of the signal; use '
                              'estimate_signal or stream')
        if self.kind == 'lpf':
            w = np.asarray(windows, dtype=np.float64)
            if w.ndim < 1 or not np.isfinite(w).all():
                raise InputError('force windows must be finite with at least one axis')
            return LowPassFilter(self.lpf_cutoff_hz,
                                 self.feature_config.sample_rate_hz).filter(w)[..., -1]
        w = _as_windows(windows, self.feature_config)
        lead = w.shape[:-1]
        feats = _features(w.reshape((-1, w.shape[-1])), self.feature_config)
        return self.predict_features(feats).reshape(lead)

    def estimate_window(self, window):
        """Estimate [N] for one window ``[shape=(window,)]``."""
        return float(self.estimate_windows(np.asarray(window)[None])[0])

    def estimate_signal(self, signal, chunk=512, workers=1):
        """Per-sample estimates [N] for a 1-D signal, ``[shape=(n - warmup_samples,)]``.

        Element ``i`` is the estimate at sample ``i + warmup_samples``. Raises
        :class:`InputError` for non-finite samples or a signal shorter than one window.
        Window models compute features and network together ``chunk`` windows at a time (the
        chunk's features stay in cache) on ``workers`` threads (one by default: on the shared
        2-core machine two threads were measured slower, 37x against 52x real time).
        """
        signal = np.asarray(signal, dtype=np.float64)
        if signal.ndim != 1:
            raise InputError(f'signal must be 1-D, got shape {signal.shape}')
        if self.kind == 'lpf':
            if signal.size == 0:
                raise InputError('signal is empty')
            return LowPassFilter(self.lpf_cutoff_hz,
                                 self.feature_config.sample_rate_hz).filter(signal)
        if self.kind == 'fused':
            return self.fused_trace(signal)['estimate']
        return features_of_signal(signal, self.feature_config, dtype=np.float64, chunk=chunk,
                                  workers=workers, apply=self.predict_features)

    def ms_signal(self, signal):
        """The MS network's per-sample estimates for a window model or the fused one."""
        feats = features_of_signal(signal, self.feature_config, dtype=np.float64)
        return self.predict_features(feats)

    def fused_trace(self, signal, initial_bias_n=0.0):
        """Run the fused estimator over a signal; every intermediate, per sample.

        Returns a dict of arrays ``[shape=(n,)]``: ``estimate``, ``bias`` (applied),
        ``raw_bias`` (the Kalman state before the offset deadband), ``bias_sigma``,
        ``lowpass``, ``ms`` (NaN during the MS warm-up) and ``state`` (index into
        :attr:`BiasObserver.STATES`).
        """
        if self.kind != 'fused':
            raise ConfigError(f'fused_trace needs a fused model, this one is {self.kind!r}')
        signal = np.asarray(signal, dtype=np.float64)
        if signal.ndim != 1 or signal.size == 0:
            raise InputError(f'signal must be 1-D and non-empty, got shape {signal.shape}')
        c = self.fusion
        lp = LowPassFilter(c.lpf_cutoff_hz, c.sample_rate_hz).filter(signal)
        slow = LowPassFilter(c.slow_cutoff_hz, c.sample_rate_hz).filter(signal)
        w = self.feature_config.window
        ms = np.full(signal.size, np.nan)
        if signal.size >= w:
            ms[w - 1:] = self.ms_signal(signal)
        obs = BiasObserver(c, initial_bias_n)
        est = np.empty(signal.size)
        bias = np.empty(signal.size)
        raw = np.empty(signal.size)
        sigma = np.empty(signal.size)
        state = np.empty(signal.size, dtype=np.int8)
        codes = {name: i for i, name in enumerate(BiasObserver.STATES)}
        lp_l, slow_l, ms_l = lp.tolist(), slow.tolist(), ms.tolist()
        for i in range(signal.size):
            m = ms_l[i]
            est[i] = obs.update(lp_l[i], slow_l[i], None if i < w - 1 else m)
            bias[i] = obs.bias
            raw[i] = obs.raw_bias
            sigma[i] = obs.p
            state[i] = codes[obs.state]
        return {'estimate': est, 'bias': bias, 'raw_bias': raw, 'bias_sigma': np.sqrt(sigma),
                'lowpass': lp,
                'ms': ms, 'state': state}

    def stream(self):
        """A fresh :class:`EstimatorStream` (online, one sample at a time)."""
        return EstimatorStream(self)

    # -- file
    def save(self, path, training=None):
        """Write the model file (see the module docstring); returns the path."""
        return save_model(path, self, training=training)


class EstimatorStream:
    """Online estimation: :meth:`push` one sample [N], get the estimate or None in warm-up.

    The low-pass filters per sample; window models keep a :class:`StreamingWindow` and run
    the very same feature and numpy network code as the batch path.
    """

    def __init__(self, estimator):
        self.estimator = estimator
        self._lpf = self._slow = self._ring = self.observer = None
        if estimator.kind in ('lpf', 'fused'):
            self._lpf = LowPassFilter(estimator.lpf_cutoff_hz,
                                      estimator.feature_config.sample_rate_hz)
        if estimator.kind != 'lpf':
            self._ring = StreamingWindow(estimator.feature_config)
        if estimator.kind == 'fused':
            c = estimator.fusion
            self._slow = LowPassFilter(c.slow_cutoff_hz, c.sample_rate_hz)
            self.observer = BiasObserver(c)
        #: the last MS estimate [N] (None before the window is full or for the low-pass)
        self.last_ms = None
        #: the last window's features (a buffer reused by the next push; None in warm-up)
        self.last_features = None

    @property
    def ready(self):
        """True once an estimate is available (the low-pass is seeded / the buffer is full)."""
        if self._ring is not None and self.estimator.kind != 'fused':
            return self._ring.full
        return self._lpf.y is not None

    @property
    def window_full(self):
        """True once the MS window is full (always True for the low-pass)."""
        return self._ring is None or self._ring.full

    def reset(self):
        """Forget all samples and warm up again (a fused model keeps its learned bias)."""
        for f in (self._lpf, self._slow):
            if f is not None:
                f.reset()
        if self._ring is not None:
            self._ring.reset()
        if self.observer is not None:
            self.observer.restart()
        self.last_ms = None
        self.last_features = None

    def tare(self):
        """Zero force now (call it with the tool in the air, spindle running).

        Fused models: the learned bias becomes the current low-passed reading and the MS
        model's current output is recorded as its in-air level (see
        :meth:`BiasObserver.tare`). The low-pass baseline has no tare of its own (it reads the
        sensor's zero); window models are drift-free and need none. Returns the bias [N]
        (0.0 when the model keeps none). Raises :class:`InputError` before the first sample.
        """
        if self.observer is None:
            return 0.0
        if self._lpf.y is None:
            raise InputError('cannot tare before the first sample')
        self.observer.tare(self._lpf.y, self.last_ms)
        return self.observer.bias

    def push(self, sample):
        """Add one sample [N]; return the estimate [N] or None while warming up.

        Non-finite samples raise :class:`InputError` and are not stored.
        """
        if self._ring is None:
            return self._lpf.update(sample)
        self._ring.push(sample)
        ms = feats = None
        if self._ring.full:
            feats = self._ring.features(copy=False)
            ms = float(_run_numpy(self.estimator._ops, feats[None])[0])
        self.last_ms = ms
        self.last_features = feats
        if self.observer is None:
            return ms
        y_lp = self._lpf.update(sample)
        return self.observer.update(y_lp, self._slow.update(sample), ms)


# ----- model files ------------------------------------------------------------------------
def save_model(path, estimator, training=None):
    """Write ``estimator`` to ``path`` (atomic: temporary name, then rename)."""
    torch = _torch()
    meta = {
        'kind': estimator.kind,
        'name': estimator.name,
        'feature_config': estimator.feature_config.to_dict(),
        'training': dict(training if training is not None else estimator.meta.get('training', {})),
    }
    state = {}
    if estimator.kind == 'fused':
        meta['fusion'] = estimator.fusion.to_dict()
    if estimator.kind == 'lpf':
        meta['lpf_cutoff_hz'] = estimator.lpf_cutoff_hz
    else:
        meta['arch'] = estimator.meta['arch']
        meta['normalisation'] = dataclasses.asdict(estimator.normalisation)
        state = {k: v.detach().cpu().clone() for k, v in estimator.network.state_dict().items()}
    for key, value in estimator.meta.items():
        meta.setdefault(key, value)
    payload = {'format': FORMAT, 'format_version': FORMAT_VERSION,
               'meta': json.dumps(meta, sort_keys=True), 'state': state}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f'.{path.name}.tmp-{os.getpid()}')
    try:
        torch.save(payload, tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def build_estimator(kind, feature_config=None, arch=None, normalisation=None, meta=None,
                    seed=0):
    """A fresh (untrained) estimator of ``kind``; networks are initialised from ``seed``."""
    torch = _torch()
    feature_config = feature_config or feature_config_for(kind)
    meta = dict(meta or {})
    if kind == 'lpf':
        return Estimator(kind, feature_config, meta=meta)
    arch = arch or default_arch(kind, feature_config.shape)
    torch.manual_seed(seed)
    network = build_network(arch)
    if normalisation is None:
        width = feature_config.shape[-1] if len(feature_config.shape) > 1 else 1
        normalisation = Normalisation([0.0] * width, [1.0] * width)
    meta['arch'] = arch
    return Estimator(kind, feature_config, network, normalisation, meta=meta)


def make_fused(ms_estimator, fusion=None):
    """A fused estimator around a trained CNN+MS model (same network and features).

    ``fusion`` defaults to :func:`grinding_force_estimator.fusion.config_from_training` of the
    MS model's training metadata: the force range of its training labels, the offset
    deadband from its validation RMSE and the tuned settling and steadiness settings (what
    the demo uses; the contact gate stays the default unless the caller sets it).
    """
    if ms_estimator.kind not in ('cnn_ms', 'fused'):
        raise ConfigError(f'a fused estimator wraps a cnn_ms model, not {ms_estimator.kind!r}')
    if fusion is None:
        fusion = config_from_training(ms_estimator.meta.get('training') or {},
                                      ms_estimator.feature_config.sample_rate_hz)
    meta = dict(ms_estimator.meta)
    meta['name'] = 'fused'
    meta['kind'] = 'fused'
    return Estimator('fused', ms_estimator.feature_config, ms_estimator.network,
                     ms_estimator.normalisation, meta=meta, fusion=fusion)


def load_model(path):
    """Load a model file into an :class:`Estimator`, refusing anything that does not fit.

    Raises :class:`ModelFileError` for a missing, truncated or corrupt file, a pickle
    payload (never executed: ``weights_only=True``), an unknown format, a future format
    version, an unknown kind, or a feature config / weights that do not fit.
    """
    torch = _torch()
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f'model file {str(path)!r} does not exist')
    try:
        with zipfile.ZipFile(path) as archive:
            bad_member = archive.testzip()       # CRC of every member: catches bit rot
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise ModelFileError(f'cannot load model file {str(path)!r} safely: not a complete '
                             f'model archive ({type(exc).__name__}: {_first_line(exc)})') from None
    if bad_member is not None:
        raise ModelFileError(f'cannot load model file {str(path)!r} safely: member '
                             f'{bad_member!r} is corrupt (CRC mismatch)')
    try:
        payload = torch.load(path, map_location='cpu', weights_only=True)
    except Exception as exc:  # torch raises many types for bad files
        raise ModelFileError(f'cannot load model file {str(path)!r} safely: '
                             f'{type(exc).__name__}: {_first_line(exc)}') from None
    if not isinstance(payload, dict) or payload.get('format') != FORMAT:
        raise ModelFileError(f'{str(path)!r} is not a grinding_force_estimator model file')
    version = payload.get('format_version')
    if not isinstance(version, int) or version > FORMAT_VERSION or version < 1:
        raise ModelFileError(f'{str(path)!r} has format_version {version!r}; this package '
                             f'reads versions 1..{FORMAT_VERSION}')
    try:
        meta = json.loads(payload['meta'])
        kind = meta['kind']
        if kind not in KINDS:
            raise ModelFileError(f'{str(path)!r} has unknown model kind {kind!r}')
        feature_config = FeatureConfig.from_dict(meta['feature_config'])
        expected = feature_config_for(kind).representation
        if feature_config.representation != expected:
            raise ModelFileError(f'{str(path)!r}: kind {kind!r} needs representation '
                                 f'{expected!r}, file has {feature_config.representation!r}')
        if kind == 'lpf':
            return Estimator(kind, feature_config, meta=meta,
                             lpf_cutoff_hz=meta.get('lpf_cutoff_hz', 5.0))
        arch = meta['arch']
        if _arch_input(arch) != _arch_input(default_arch(kind, feature_config.shape)):
            raise ModelFileError(f'{str(path)!r}: architecture input {_arch_input(arch)} does '
                                 f'not fit the feature shape {feature_config.shape}')
        network = build_network(arch)
        state = payload['state']
        for name, tensor in state.items():
            if not bool(torch.isfinite(tensor).all()):
                raise ModelFileError(f'{str(path)!r}: weights {name!r} contain NaN or Inf')
        network.load_state_dict(state, strict=True)
        network.eval()
        normalisation = Normalisation(**meta['normalisation'])
        fusion = FusionConfig.from_dict(meta['fusion']) if kind == 'fused' else None
        return Estimator(kind, feature_config, network, normalisation, meta=meta, fusion=fusion)
    except ModelFileError:
        raise
    except (ConfigError, KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise ModelFileError(f'{str(path)!r} does not fit: {type(exc).__name__}: '
                             f'{_first_line(exc, 300)}') from None


def _first_line(exc, limit=200):
    """The first line of an exception's message (some torch errors have none)."""
    return (str(exc).splitlines() or [''])[0][:limit]


def _arch_input(arch):
    return {k: arch.get(k) for k in ('type', 'n_in', 'steps', 'length')}


def shipped_model_path():
    """Path of the shipped CNN+MS(LC) model (package share dir, else the source tree)."""
    try:
        from ament_index_python.packages import get_package_share_directory
        candidate = Path(get_package_share_directory('grinding_force_estimator')) / 'models' / \
            'cnn_ms.pt'
        if candidate.is_file():
            return candidate
    except Exception:  # ament index absent or package not installed through colcon
        pass
    return Path(__file__).resolve().parent.parent / 'models' / 'cnn_ms.pt'
