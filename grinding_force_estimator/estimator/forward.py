"""The networks' architecture and their numpy forward pass (no torch).

:func:`layers` is the one description of an architecture: the layer sequence that
:mod:`grinding_force_estimator.training.network` builds in torch for training and that
:class:`Forward` evaluates in numpy for serving. The parameters are named as in the torch
``nn.Sequential`` (``'<layer index>.weight'``, ``'<layer index>.bias'``).

Architectures (``arch['type']``):

* ``'tdnn'`` (the paper's TDNN): input (T, C) time-major features; Conv1d k=3 -> 20 channels;
  AvgPool 2/2; Conv1d k=2 -> 10; AvgPool 2/2; flatten; FC 30; FC 30; FC 1; ReLU after every
  hidden layer (5,021 parameters at 17 x 45).
* ``'raw_cnn'``: the same kind of stack on a raw force signal (one input channel).
* ``'fnn'``: flatten; FC 50; FC 50; FC 1.

:class:`Forward` folds the input and label normalisation and the average pools into the
weighted layers, so a TDNN runs as two convolutions (each one im2col copy and one matrix
product, the bias inside it) and three matrix products, with ReLUs in place. One
implementation serves one window (the 1 kHz node) and batches (training metrics, replay):
buffers are preallocated per batch size and thread. The BLAS rounds a product of one row
differently from a product of many, so one window and a batch agree to about 1e-15 N, not
bit for bit (tested to 1e-12).
"""

import dataclasses
import functools
import math
import threading

import numpy as np

from grinding_force_estimator.errors import ConfigError, ModelFileError
from grinding_force_estimator.estimator.linalg import row_step

# ----- architecture -------------------------------------------------------------------------
def default_arch(kind, feature_shape):
    """Architecture sizes of a model ``kind`` for the per-window feature shape."""
    if kind in ('fnn', 'fnn_ms'):
        return {'type': 'fnn', 'n_in': int(np.prod(feature_shape)), 'hidden': [50, 50]}
    if kind == 'cnn':
        return {'type': 'raw_cnn', 'length': int(feature_shape[0]),
                'conv': [[8, 9, 2], [16, 5, 2]], 'pool': 2, 'hidden': [30, 30]}
    if kind in ('cnn_ms', 'cnn_stft', 'cnn_mfcc', 'cnn_ms_all', 'fused'):
        return {'type': 'tdnn', 'steps': int(feature_shape[0]), 'n_in': int(feature_shape[1]),
                'conv': [[20, 3, 1], [10, 2, 1]], 'pool': 2, 'hidden': [30, 30]}
    raise ConfigError(f'model kind {kind!r} has no network architecture')


def arch_input(arch):
    """The part of ``arch`` that must fit the features: type and input sizes."""
    return {k: arch.get(k) for k in ('type', 'n_in', 'steps', 'length')}


def layers(arch):
    """The layer sequence of ``arch``: tuples ``('permute',)``, ``('unsqueeze',)``,
    ``('conv', c_in, c_out, k, stride)``, ``('relu',)``, ``('pool', p)``, ``('flatten',)``,
    ``('linear', n_in, n_out)``. Raises :class:`ConfigError` for an unknown type or sizes
    that leave no time step."""
    if not isinstance(arch, dict):
        raise ConfigError(f'architecture must be a dict, got {type(arch).__name__}')
    t = arch.get('type')
    out = []
    try:
        if t == 'fnn':
            out.append(('flatten',))
            n = int(arch['n_in'])
        elif t in ('tdnn', 'raw_cnn'):
            if t == 'tdnn':
                out.append(('permute',))
                channels, length = int(arch['n_in']), int(arch['steps'])
            else:
                out.append(('unsqueeze',))
                channels, length = 1, int(arch['length'])
            p = int(arch['pool'])
            for c_out, k, stride in arch['conv']:
                out += [('conv', channels, int(c_out), int(k), int(stride)), ('relu',),
                        ('pool', p)]
                channels = int(c_out)
                length = ((length - int(k)) // int(stride) + 1) // p
                if length < 1:
                    raise ConfigError(f'architecture {arch} leaves no time steps')
            out.append(('flatten',))
            n = channels * length
        else:
            raise ConfigError(f'unknown architecture type {t!r}')
        for h in arch['hidden']:
            out += [('linear', n, int(h)), ('relu',)]
            n = int(h)
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f'architecture {arch!r} is incomplete: {type(exc).__name__}: '
                          f'{exc}') from None
    out.append(('linear', n, 1))
    return out


def parameter_shapes(arch):
    """``{name: shape}`` of every parameter of ``arch`` (torch names and layouts)."""
    shapes = {}
    for i, layer in enumerate(layers(arch)):
        if layer[0] == 'conv':
            _, c_in, c_out, k, _ = layer
            shapes[f'{i}.weight'], shapes[f'{i}.bias'] = (c_out, c_in, k), (c_out,)
        elif layer[0] == 'linear':
            _, n_in, n_out = layer
            shapes[f'{i}.weight'], shapes[f'{i}.bias'] = (n_out, n_in), (n_out,)
    return shapes


def count_parameters(arch):
    """Number of trainable parameters of ``arch`` (5,021 for the paper's TDNN)."""
    return int(sum(np.prod(s) for s in parameter_shapes(arch).values()))


# ----- normalisation ------------------------------------------------------------------------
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


# ----- compiling an architecture and its weights --------------------------------------------
def _ops(arch, weights):
    """The layers as numpy ops on time-major activations, with their weights."""
    shapes = parameter_shapes(arch)
    for name, shape in shapes.items():
        w = weights.get(name)
        if w is None:
            raise ModelFileError(f'weights {name!r} are missing')
        if tuple(np.shape(w)) != shape:
            raise ModelFileError(f'weights {name!r} have shape {tuple(np.shape(w))}, the '
                                 f'architecture needs {shape}')
        if not np.isfinite(w).all():
            raise ModelFileError(f'weights {name!r} contain NaN or Inf')
    extra = sorted(set(weights) - set(shapes))
    if extra:
        raise ModelFileError(f'weights {extra} do not belong to the architecture')
    ops = []
    for i, layer in enumerate(layers(arch)):
        kind = layer[0]
        if kind == 'conv':
            w = np.asarray(weights[f'{i}.weight'], np.float64)           # (O, C, K)
            o, c, k = w.shape
            ops.append(['conv', w.transpose(2, 1, 0).reshape(k * c, o),
                        np.asarray(weights[f'{i}.bias'], np.float64), k, layer[4]])
        elif kind == 'linear':
            ops.append(['linear', np.asarray(weights[f'{i}.weight'], np.float64).T,
                        np.asarray(weights[f'{i}.bias'], np.float64)])
        else:
            ops.append([kind] + list(layer[1:]))
    return ops


def _fold(ops, normalisation, feature_shape):
    """Fold the normalisation, the pools and the label scaling into the weighted layers.

    Result: ops of the kinds ``conv`` (W ``[shape=(k C, O)]``, b, k, stride), ``relu``,
    ``reshape`` (to ``[shape=(B, N)]`` time-major) and ``linear`` (W ``[shape=(N, O)]``, b),
    computing exactly the network's function: normalisation -> first weighted layer;
    ``pool`` + ``conv`` -> one strided conv; ``pool`` + ``flatten`` + ``linear`` -> a
    time-major reshape and one linear layer; label scaling -> the last linear layer.
    """
    channels = feature_shape[-1] if len(feature_shape) > 1 else 1
    mean = np.broadcast_to(np.asarray(normalisation.input_mean, np.float64), (channels,))
    scale = np.broadcast_to(1.0 / np.asarray(normalisation.input_std, np.float64),
                            (channels,))
    out, folded, i = [], False, 0
    shape = tuple(feature_shape)     # (T, C) time-major, or (N,) flat
    permuted = False                 # torch's layout is (B, C, T) after a permute
    while i < len(ops):
        op = ops[i]
        kind = op[0]
        if kind in ('conv', 'linear') and not folded:
            rows = np.arange(op[1].shape[0]) % channels
            w = op[1] * scale[rows][:, None]
            b = op[2] - (mean[rows] * scale[rows]) @ op[1]
            op = [kind, w, b] + op[3:]
            folded = True
        if kind == 'permute':                 # torch (B, C, T); numpy keeps (B, T, C)
            permuted = True
        elif kind == 'unsqueeze':             # (B, L) -> (B, L, 1)
            shape, permuted = (shape[0], 1), True
            out.append(['reshape', shape])
        elif kind == 'pool' and i + 1 < len(ops) and ops[i + 1][0] == 'conv':
            p = op[1]
            _, wmat, bias, k, stride = ops[i + 1]
            c = wmat.shape[0] // k
            w_new = np.zeros((k * p * c, wmat.shape[1]))
            for j in range(k):
                for q in range(p):
                    w_new[(p * j + q) * c:(p * j + q + 1) * c] = wmat[j * c:(j + 1) * c] / p
            t_pooled = shape[0] // p
            shape = ((t_pooled - k) // stride + 1, wmat.shape[1])
            out.append(['conv', w_new, bias, k * p, stride * p])
            i += 1
        elif kind == 'pool' and i + 2 < len(ops) and ops[i + 1][0] == 'flatten' \
                and ops[i + 2][0] == 'linear' and permuted:
            p = op[1]
            t_in, c = shape
            t_out = t_in // p
            wt, bias = ops[i + 2][1], ops[i + 2][2]
            # torch flattens (C, T) channel-major; rows beyond t_out * p get zero weight
            w_new = np.zeros((t_in * c, wt.shape[1]))
            for tz in range(t_out * p):
                for ch in range(c):
                    w_new[tz * c + ch] = wt[ch * t_out + tz // p] / p
            out += [['reshape', (t_in * c,)], ['linear', w_new, bias]]
            shape, permuted = (wt.shape[1],), False
            i += 2
        elif kind == 'conv':
            _, wmat, bias, k, stride = op
            shape = ((shape[0] - k) // stride + 1, wmat.shape[1])
            out.append(op)
        elif kind == 'flatten':
            if permuted and shape[1] > 1:
                raise ModelFileError('a channel-major flatten without a following pool and '
                                     'linear layer has no numpy implementation')
            shape = (int(np.prod(shape)),)
            permuted = False
            out.append(['reshape', shape])
        elif kind == 'linear':
            shape = (op[1].shape[1],)
            out.append(op)
        elif kind == 'relu':
            out.append(op)
        else:
            raise ModelFileError(f'layer {kind!r} has no numpy implementation here')
        i += 1
    last = out[-1]
    out[-1] = ['linear', last[1] * normalisation.label_std,
               last[2] * normalisation.label_std + normalisation.label_mean]
    return [tuple(np.ascontiguousarray(a) if isinstance(a, np.ndarray) else a for a in op)
            for op in out]


class Forward:
    """The compiled numpy network: ``forward(feats)`` ``[shape=(B,) + feature_shape]`` ->
    estimates [N] ``[shape=(B,)]`` (a buffer reused by the next call of the same batch size
    in the same thread; copy it to keep it).

    Per (thread, batch size) a workspace holds every activation and im2col buffer and the
    prebuilt numpy calls; the last few batch sizes are kept.
    """

    _KEEP = 4      # workspaces kept per thread (the node uses one, replay two or three)

    def __init__(self, arch, weights, normalisation, feature_shape):
        self.feature_shape = tuple(int(s) for s in feature_shape)
        self.ops = _fold(_ops(arch, weights), normalisation, self.feature_shape)
        self._local = threading.local()

    def __getstate__(self):          # thread-local workspaces are not picklable
        return {k: v for k, v in self.__dict__.items() if k != '_local'}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._local = threading.local()

    def _workspace(self, batch):
        spaces = getattr(self._local, 'spaces', None)
        if spaces is None:
            spaces = self._local.spaces = {}
        ws = spaces.get(batch)
        if ws is None:
            if len(spaces) >= self._KEEP:
                spaces.pop(next(iter(spaces)))
            ws = spaces[batch] = self._build(batch)
        return ws

    def _build(self, batch):
        """``(input buffer, calls, output vector)`` for ``batch`` windows.

        Activations are contiguous (a matrix product writes fastest into contiguous rows). A
        conv copies its im2col columns into a buffer whose last column is ones, and its weight
        matrix carries the bias in the last row, so a conv is one copy and one matrix product;
        a linear layer is a product and a bias add; a ReLU one in-place maximum.
        """
        inp = np.empty((batch,) + self.feature_shape)
        x = inp if len(self.feature_shape) == 2 else inp.reshape(batch, -1)
        calls = []
        e = x.itemsize
        for op in self.ops:
            kind = op[0]
            if kind == 'reshape':
                x = x.reshape((batch,) + op[1])
            elif kind == 'relu':
                calls.append(functools.partial(np.maximum, x, 0.0, out=x))
            elif kind == 'conv':
                _, w, b, k, stride = op
                _, t, c = x.shape
                t_out = (t - k) // stride + 1
                view = np.lib.stride_tricks.as_strided(
                    x, (batch, t_out, k * c), (t * c * e, stride * c * e, e), writeable=False)
                cols = np.ones((batch * t_out, k * c + 1))
                y = np.empty((batch * t_out, w.shape[1]))
                calls.append(functools.partial(
                    np.copyto, cols[:, :k * c].reshape(view.shape), view))
                calls += self._product(cols, np.vstack([w, b[None]]), y)
                x = y.reshape(batch, t_out, w.shape[1])
            elif kind == 'linear':
                _, w, b = op
                y = np.empty((batch, w.shape[1]))
                calls += self._product(x, w, y)
                calls.append(functools.partial(np.add, y, b, out=y))
                x = y
        return inp, tuple(calls), x[:, 0]

    @staticmethod
    def _product(a, w, y):
        """Calls computing ``y = a @ w`` in row blocks (see :mod:`~.linalg`)."""
        step = row_step(a.shape[1], w.shape[1])
        return [functools.partial(np.matmul, a[r:r + step], w, out=y[r:r + step])
                for r in range(0, a.shape[0], step)]

    def __call__(self, feats):
        batch = feats.shape[0]
        last = getattr(self._local, 'last', None)     # the node's path: always one window
        if last is None or last[0] != batch:
            last = self._local.last = (batch,) + self._workspace(batch)
        _, inp, calls, out = last
        np.copyto(inp, feats)
        for call in calls:
            call()
        return out

    def bound_calls(self):
        """A private one-window workspace ``(input, calls, out)``: write a window's features
        into ``input`` ``[shape=(1,) + feature_shape]``, run the ``calls`` (a tuple of
        functions of no argument) in order, and ``out[0]`` is its estimate [N]. The calls may
        be spread over several samples (the fused estimator's schedule)."""
        return self._build(1)

    def bound(self):
        """A private one-window workspace ``(input, run)`` for one caller (the 1 kHz stream):
        write a window's features into ``input`` ``[shape=(1,) + feature_shape]``, then
        ``run()`` returns its estimate [N] (a float): no copy of the features and no lookup
        per call. The same calls as :meth:`__call__` (tested equal)."""
        inp, calls, out = self.bound_calls()

        def run():
            for call in calls:
                call()
            return float(out[0])
        return inp, run

    def batch(self, feats, chunk=4096):
        """Estimates [N] of any number of windows ``[shape=(B,) + feature_shape]`` as a new
        array ``[shape=(B,)]``, ``chunk`` windows at a time."""
        feats = np.asarray(feats, dtype=np.float64)
        if feats.shape[1:] != self.feature_shape:
            raise ConfigError(f'features of shape {feats.shape[1:]} do not fit the network '
                              f'input {self.feature_shape}')
        out = np.empty(feats.shape[0])
        for s in range(0, feats.shape[0], chunk):
            part = feats[s:s + chunk]
            out[s:s + part.shape[0]] = self(part)
        return out
