"""Training: a :class:`TrainConfig` and a dataset in, a trained estimator (a model file) out.

:func:`train_arrays` is the loop: inputs normalised per feature channel (last axis; one scalar
for raw force) and labels normalised, both from the training windows only; Adam, MSE loss,
mini-batches drawn in a seeded order; the final weights are kept (no checkpoint selection).
:func:`train_on_dataset` reads the training trials (:mod:`~.dataset`), their windows
(:mod:`~.windows`, cached), holds out one trial per z command for the validation metrics
(when there are at least five per command), trains, and records the training facts the model
file carries (:mod:`~.facts`). The same settings give the same model: the network is
initialised from ``seed``, the data order and the augmentation come from generators seeded
with it, and torch runs with a fixed thread count.

Two recipes (:data:`PAPER`, :data:`LAW`): the paper's training (1000 epochs, no
augmentation), kept for the paper's columns of the reproduction, and the one the shipped
models use (300 epochs with the spectral shift of :mod:`~.augment`): a TDNN trained the
paper's way on few levels learns to recognise the levels instead of reading the
frequency-force law (``docs/calibration.md``).
"""

import dataclasses
import math
import time
from pathlib import Path

import numpy as np

from grinding_force_estimator import settings
from grinding_force_estimator.training.dataset import (LABELS, contact_end_indices, load_trials,
                                              manifest_hash, split_validation, with_labels)
from grinding_force_estimator.errors import ConfigError, GfeError, InputError
from grinding_force_estimator.training.facts import fuse, training_extras
from grinding_force_estimator.estimator.forward import Normalisation, default_arch
from grinding_force_estimator.progress import to_stderr
from grinding_force_estimator.estimator.runtime import KINDS, Estimator, feature_config_for
from grinding_force_estimator.settings import setting
from grinding_force_estimator.training.windows import (DEFAULT_TRAIN_STRIDE, WindowSet,
                                                       cached_window_set)
from grinding_force_estimator.estimator.model_file import save_model

#: Centred-framing padding of the spectral models (see :func:`model_feature_config`).
PAD_MODES = ('reflect', 'constant')


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Every training setting with its default (the ``gfe train`` options of the same names;
    the model file records them in its ``training`` meta: :func:`recorded_config`)."""

    epochs: int = setting(1000, "Training epochs (the paper's 1000)", low=1, high=100000)
    batch_size: int = setting(512, 'Mini-batch size [windows]', low=1, high=1 << 20)
    lr: float = setting(1e-3, "Adam's learning rate", low=1e-7, high=1.0)
    stride: int = setting(DEFAULT_TRAIN_STRIDE, 'Training window stride [samples]', low=1,
                          high=100000)
    seed: int = setting(0, 'Seed of the initial weights, the data order and the '
                        'augmentation', low=0)
    threads: int = setting(1, 'torch CPU threads (fixed for reproducibility)', low=1, high=256)
    pad_mode: str = setting(
        PAD_MODES[0], 'STFT padding of the spectral models: reflect keeps a constant offset out '
        'of every band but the lowest (zero padding leaks the force level into all of them)',
        choices=PAD_MODES)
    drop_low: int = setting(-1, "Lowest mel bands removed (-1: the kind's own, 5 for MS)",
                            low=-1, high=63)
    labels: str = setting(
        LABELS[0], 'Label source: the reference sensor, or the wrist sensor itself, '
        'zero-phase 5 Hz low-passed, in trials recorded right after taring (tared-sensor)',
        choices=LABELS)
    validation: bool = setting(True, 'Hold out one trial per z command for the validation '
                               'metrics (when a command has >= 5 trials)')
    air_windows: bool = setting(
        False, 'Also train on the windows before the contact phase (the tool in the air, the '
        'touch-down, the ramp; label: the reference force, ~0 N in the air)')
    shift_bands: float = setting(
        0.0, 'Spectral shift: each training window shifted by up to this many mel bands, its '
        'label moved along the frequency-force law fitted to the training windows (0: off; '
        'the shipped models: 3)', low=0.0, high=10.0)

    def __post_init__(self):
        settings.validate(self)

    def replace(self, **changes):
        """A copy with ``changes`` applied (validated; unknown names refused)."""
        return settings.from_mapping(type(self), dict(settings.to_dict(self), **changes),
                                     'training settings')


#: The paper's training (the reproduction's paper columns).
PAPER = TrainConfig()
#: The training of the shipped models: the spectral shift, 300 epochs (issue 13: held-out
#: RMSE 0.345 N against 1.14-1.39 N without the shift; ``docs/calibration.md``).
LAW = TrainConfig(epochs=300, shift_bands=3.0)


def fit_normalisation(x, y, raw):
    """:class:`Normalisation` from training windows ``x`` and labels ``y`` [N] only.

    Raw force: one scalar mean/std; features: mean/std per last-axis channel.
    """
    x = np.asarray(x, dtype=np.float64)
    if raw:
        mean, std = [float(x.mean())], [float(x.std())]
    else:
        axes = tuple(range(x.ndim - 1))
        mean, std = x.mean(axis=axes).tolist(), x.std(axis=axes).tolist()
    std = [s if s > 1e-12 else 1.0 for s in std]
    ls = float(np.std(y))
    return Normalisation(mean, std, float(np.mean(y)), ls if ls > 1e-12 else 1.0)


def _rmse(pred, y):
    return float(np.sqrt(np.mean((np.asarray(pred, np.float64) - np.asarray(y, np.float64)) ** 2)))


def train_arrays(kind, feature_config, x, y, x_val=None, y_val=None, config=PAPER,
                 progress=to_stderr, name=None, report_every=None):
    """Train a model of ``kind`` on features ``x`` ``[shape=(m,) + feature_config.shape]``
    and labels ``y`` [N] ``[shape=(m,)]`` with the :class:`TrainConfig` ``config``; returns
    ``(estimator, info)``.

    ``estimator`` holds the trained weights (numpy inference ready); ``info`` has train/val
    RMSE [N], the loss curve, the parameter count and the wall time [s]. ``lpf`` needs no
    training and is returned as is.
    """
    t_start = time.perf_counter()
    if kind not in KINDS:
        raise ConfigError(f'unknown model kind {kind!r}; expected one of {KINDS}')
    meta = {'name': name or kind}
    if kind == 'lpf':
        est = Estimator('lpf', feature_config, meta=meta)
        return est, {'wall_time_s': time.perf_counter() - t_start, 'parameters': 0,
                     'train_rmse': None}
    x = np.asarray(x, dtype=np.float32)
    y = np.asarray(y, dtype=np.float32)
    if x.shape[0] == 0:
        raise InputError(f'no training windows for model {kind!r} (no contact-phase windows)')
    if x.shape[1:] != tuple(feature_config.shape) or y.shape != (x.shape[0],):
        raise InputError(f'training arrays have shapes {x.shape}, {y.shape}; expected '
                         f'(m,) + {feature_config.shape} and (m,)')
    if config.shift_bands and feature_config.representation != 'ms':
        raise ConfigError(f'shift_bands applies to log-mel models, not {kind!r}')
    import torch
    from grinding_force_estimator.training.augment import SpectralShift
    from grinding_force_estimator.training.network import (build_network, count_parameters,
                                                           weights_of)
    torch.set_num_threads(config.threads)
    norm = fit_normalisation(x, y, raw=feature_config.representation == 'raw')
    arch = default_arch(kind, feature_config.shape)
    torch.manual_seed(config.seed)
    net = build_network(arch)
    mean = torch.tensor(np.asarray(norm.input_mean, np.float32))
    scale = torch.tensor(1.0 / np.asarray(norm.input_std, np.float32))
    xt = (torch.from_numpy(x) - mean) * scale
    yt = (torch.from_numpy(y) - norm.label_mean) / norm.label_std
    has_val = x_val is not None and len(y_val) > 0
    if has_val:
        xv = (torch.from_numpy(np.asarray(x_val, np.float32)) - mean) * scale
        yv = np.asarray(y_val, np.float64)

    def predict(xs):
        net.eval()
        with torch.no_grad():
            out = torch.cat([net(xs[i:i + 8192])[:, 0] for i in range(0, xs.shape[0], 8192)])
        net.train()
        return out.double().numpy() * norm.label_std + norm.label_mean

    shift = SpectralShift.for_windows(x, y, feature_config, config.shift_bands, config.seed)
    x_raw, y_raw = torch.from_numpy(x), torch.from_numpy(y)
    opt = torch.optim.Adam(net.parameters(), lr=config.lr)
    gen = torch.Generator().manual_seed(config.seed)
    m, epochs = xt.shape[0], config.epochs
    report_every = report_every or max(1, epochs // 20)
    curve = []
    net.train()
    label = name or kind
    for epoch in range(1, epochs + 1):
        perm = torch.randperm(m, generator=gen)
        total = 0.0
        for i in range(0, m, config.batch_size):
            idx = perm[i:i + config.batch_size]
            opt.zero_grad(set_to_none=True)
            if shift is not None:
                xb, yb = shift.batch(x_raw, y_raw, idx)
                xb, yb = (xb - mean) * scale, (yb - norm.label_mean) / norm.label_std
            else:
                xb, yb = xt[idx], yt[idx]
            loss = torch.nn.functional.mse_loss(net(xb)[:, 0], yb)
            loss.backward()
            opt.step()
            total += loss.item() * idx.numel()
        if epoch % report_every == 0 or epoch == epochs:
            train_rmse_n = math.sqrt(total / m) * norm.label_std
            point = {'epoch': epoch, 'train_rmse_batch': train_rmse_n}
            if has_val:
                point['val_rmse'] = _rmse(predict(xv), yv)
            curve.append(point)
            elapsed = time.perf_counter() - t_start
            eta = elapsed / epoch * (epochs - epoch)
            val_txt = f' val RMSE {point["val_rmse"]:.3f} N' if has_val else ''
            progress(f'[train {label}] epoch {epoch}/{epochs} train RMSE {train_rmse_n:.3f} N'
                     f'{val_txt} ({elapsed:.0f} s, ETA {eta:.0f} s)')
    net.eval()
    est = Estimator(kind, feature_config, weights_of(net), norm, meta=dict(meta), arch=arch)
    info = {'train_rmse': _rmse(est.predict_features(x), y),
            'val_rmse': _rmse(est.predict_features(x_val), y_val) if has_val else None,
            'curve': curve, 'parameters': count_parameters(net),
            'wall_time_s': time.perf_counter() - t_start}
    return est, info


#: TrainConfig fields the model file keeps in its feature config instead (said once there).
IN_FEATURE_CONFIG = ('drop_low', 'pad_mode')


def recorded_config(config):
    """The :class:`TrainConfig` as the model file's ``training`` meta records it: every field
    once, flat, except :data:`IN_FEATURE_CONFIG` (the feature config holds their resolved
    values)."""
    return {k: v for k, v in settings.to_dict(config).items() if k not in IN_FEATURE_CONFIG}


def model_feature_config(kind, drop_low=None, pad_mode=PAD_MODES[0]):
    """Feature config of ``kind``: the paper's settings, ``drop_low`` lowest mel bands removed
    (-1 or None: the kind's own), and centred-framing padding ``pad_mode`` for the spectral
    kinds.

    ``pad_mode`` defaults to ``'reflect'`` (not the package default ``'constant'``): zero
    padding puts a step of the window's mean force at both edges of the outer frames, and
    that step's leakage makes 8 of the 17 frames depend on the absolute force level in every
    kept band (up to about 3 in log units between 1 N and 3 N of offset), which would undo the
    offset invariance the low-band cut is meant to give. Reflection padding of a constant is
    constant, so a constant offset changes only the lowest band.
    """
    if kind not in KINDS:
        raise ConfigError(f'unknown model kind {kind!r}; expected one of {KINDS}')
    overrides = {}
    if feature_config_for(kind).representation != 'raw':
        overrides['pad_mode'] = pad_mode
    if drop_low is not None and drop_low != -1:
        if isinstance(drop_low, bool) or not isinstance(drop_low, int) or drop_low < 0:
            raise ConfigError(f'drop_low={drop_low!r}: must be an integer >= 0')
        if feature_config_for(kind).representation not in ('ms', 'stft'):
            raise ConfigError(f'drop_low applies to mel/STFT models, not {kind!r}')
        overrides['drop_low'] = drop_low
    return feature_config_for(kind, **overrides)


def _dataset_name(data_dir):
    """A dataset's name for the model file: its directory name (no machine's paths)."""
    return Path(data_dir).resolve().name


def train_on_dataset(data_dir, kind, config=None, trials=None, cache=True, progress=to_stderr,
                     name=None, from_model=None, air_data=None, **changes):
    """Train ``kind`` on the training trials of dataset ``data_dir`` with the
    :class:`TrainConfig` ``config`` (default :data:`PAPER`; ``changes`` override its fields);
    returns ``(estimator, training_metadata)``, the metadata being what the model file
    records.

    ``trials``: preloaded training trials (else read from the bags). ``kind='fused'`` trains
    the CNN+MS network exactly as 'cnn_ms' (or takes the trained cnn_ms model file
    ``from_model``) and wraps it with :func:`~grinding_force_estimator.training.facts.fuse`.
    ``air_data``: a dataset of in-air recordings (e.g.
    :func:`grinding_force_estimator.experiments.air.air_dataset`: the tool moving in the air,
    spindle on) whose every window is added as well (implies ``air_windows``). Raises
    :class:`InputError` when the data dir is bad or there are no contact-phase windows.
    """
    t_start = time.perf_counter()
    config = (config or PAPER).replace(**changes) if changes else (config or PAPER)
    if kind == 'fused':
        if trials is None:
            trials = load_trials(data_dir, split='train')
        if from_model is not None:
            from grinding_force_estimator.estimator.model_file import load_model
            ms_est = load_model(from_model)
            if ms_est.kind != 'cnn_ms':
                raise ConfigError(f'--from {str(from_model)!r} is a {ms_est.kind!r} model; a '
                                  'fused model wraps a cnn_ms model')
            ms_est.meta.setdefault('training', {})['from_model'] = Path(from_model).name
        else:
            ms_est, _ = train_on_dataset(data_dir, 'cnn_ms', config, trials, cache, progress,
                                         name, air_data=air_data)
        fused, training = fuse(ms_est, data_dir, trials, config.stride, cache,
                               config.validation,
                               None if from_model is not None else config.labels, progress)
        training['wall_time_s'] = time.perf_counter() - t_start
        return fused, training
    if from_model is not None:
        raise ConfigError('--from applies to --model fused only')
    air_windows = config.air_windows or air_data is not None
    if air_windows and (kind == 'lpf' or feature_config_for(kind).representation == 'raw'):
        raise ConfigError(f'air_windows applies to the spectral models, not {kind!r}')
    fc = model_feature_config(kind, config.drop_low, config.pad_mode)
    stride, labels = config.stride, config.labels
    mhash = manifest_hash(data_dir)
    if trials is None:
        trials = load_trials(data_dir, split='train')
    train_trials, val_trials = split_validation(trials) if config.validation else (trials, [])
    train_trials = with_labels(train_trials, labels)
    val_trials = with_labels(val_trials, labels)
    if kind == 'lpf':  # nothing to fit: only check that there is something to filter
        n = sum(contact_end_indices(t, fc.window, stride).size for t in train_trials)
        ws = WindowSet(np.empty((n, 0), np.float32), np.zeros(n, np.float32),
                       np.zeros(n, np.int32), np.zeros(n, np.int64), [])
    else:
        ws = cached_window_set(data_dir, train_trials, fc, stride, cache, labels)
        wa = cached_window_set(data_dir, train_trials, fc, stride, cache, labels,
                               air=True) if air_windows else ws
    if len(ws) == 0:
        raise InputError(f'data dir {str(data_dir)!r}: no contact-phase windows in the '
                         f'{len(train_trials)} training trials (window {fc.window}, '
                         f'stride {stride})')
    wv = cached_window_set(data_dir, val_trials, fc, stride, cache, labels) \
        if val_trials and kind != 'lpf' else None
    air_n = len(wa) - len(ws) if air_windows else 0
    air_extra = 0
    if air_data is not None:
        air_trials = with_labels(load_trials(air_data, split='train'), labels)
        wd = cached_window_set(air_data, air_trials, fc, stride, cache, labels, air=True)
        if len(wd) == 0:
            raise InputError(f'air data dir {str(air_data)!r}: no windows in its '
                             f'{len(air_trials)} training trials')
        air_extra = len(wd)
        wa = WindowSet(np.concatenate([wa.x, wd.x]), np.concatenate([wa.y, wd.y]),
                       np.concatenate([wa.trial, wd.trial + len(wa.names)]),
                       np.concatenate([wa.end, wd.end]), wa.names + wd.names)
        air_n += air_extra
    progress(f'[train {name or kind}] {len(ws)} training windows from {len(train_trials)} '
             f'trials{f" + {air_n} before contact / in the air" if air_windows else ""}, '
             f'{len(wv) if wv else 0} validation windows from {len(val_trials)} trials '
             f'(stride {stride}), features {fc.shape}, labels {labels}')
    xt, yt = (wa.x, wa.y) if air_windows else (ws.x, ws.y)
    est, info = train_arrays(kind, fc, xt, yt, wv.x if wv else None, wv.y if wv else None,
                             config, progress=progress, name=name)
    import torch
    training = {
        'dataset': _dataset_name(data_dir), 'manifest_sha256': mhash,
        **recorded_config(config.replace(stride=stride, labels=labels,
                                         air_windows=air_windows)),
        'kind': kind, 'optimizer': 'Adam', 'loss': 'MSE', 'torch_version': torch.__version__,
        'label': ('reference force.z at the window\'s last sample' if labels == 'reference'
                  else 'wrist force.z, zero-phase 5 Hz low-pass, at the window\'s last sample'),
        'train_trials': [t.name for t in train_trials],
        'val_trials': [t.name for t in val_trials],
        'train_windows': len(ws) + air_n, 'val_windows': len(wv) if wv else 0,
        'air_train_windows': air_n,
        'air_data': None if air_data is None else _dataset_name(air_data),
        'air_data_sha256': None if air_data is None else manifest_hash(air_data),
        'air_data_windows': air_extra,
        'train_rmse': info.get('train_rmse'), 'val_rmse': info.get('val_rmse'),
        'parameters': info.get('parameters', 0), 'curve': info.get('curve', []),
        'train_wall_time_s': info['wall_time_s'],
    }
    if kind == 'lpf':
        training['epochs'] = 0
    else:
        training.update(training_extras(est, train_trials, ws, fc, stride))
    training['wall_time_s'] = time.perf_counter() - t_start
    est.meta['training'] = training
    return est, training


def save_trained(est, training, out):
    """Write the model file (atomic); returns its path."""
    try:
        return save_model(out, est, training=training)
    except OSError as exc:
        raise GfeError(f'cannot write model file {str(out)!r}: {exc}') from None
