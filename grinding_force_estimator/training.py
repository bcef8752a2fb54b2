"""Training: contact-phase windows from dataset bags, cached features, the training loop.

Data (one trial = one rosbag2 directory of a dataset, see ``docs/DEVELOPING.md``):

* input: the wrist ``/ft_sensor/wrench`` ``force.z`` [N], one sample per millisecond;
* label: the reference ``/worktable/wrench`` ``force.z`` [N] at the **last sample of the
  window** (linearly interpolated onto the wrist stamps), the online-honest alignment: an
  estimate made at sample ``i`` from samples ``i - 511 .. i`` is scored against the true force
  at ``i``, so the estimator's lag is part of its error;
* windows: the ``window`` (512) samples ending at sample ``i`` for every ``i`` on the grid
  ``window - 1 + stride * j`` whose stamp lies in the trial's contact phase
  (``contact_phase_ns: [start, end]`` of the manifest); see :func:`contact_end_indices`.

Training (:func:`train_arrays`): inputs normalised per feature channel (last axis; one scalar
for raw force) and labels normalised, both from the training windows only; Adam (lr 1e-3), MSE
loss, mini-batches drawn in a seeded order, the paper's 1000 epochs by default; the final
weights are kept (no checkpoint selection). A validation split of whole training trials (one
trial per z command when there are at least five per command) is held out for the reported
validation metrics only. The same seed gives the same model: the network is initialised from
``seed``, the data order comes from a generator seeded with ``seed``, and torch runs with a
fixed thread count (1 by default).

Features are computed once per (dataset, feature config, stride, split) and cached as ``.npz``
in ``DIR/.gfe_cache/`` (keyed by the manifest hash and the feature config), so repeated
trainings (the ablations, the reproduction) pay for them once.
"""

import dataclasses
import hashlib
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from grinding_force_estimator.errors import ConfigError, GfeError, InputError
from grinding_force_estimator.features import features_of_signal
from grinding_force_estimator.filters import LowPassFilter
from grinding_force_estimator.forward import Normalisation, default_arch
from grinding_force_estimator.io import topics
from grinding_force_estimator.runtime import KINDS, Estimator, feature_config_for, make_fused

#: Training stride [samples]: one window every 64 ms of contact phase (neighbours overlap by
#: 448 of 512 samples). With the full Data1 (70 training trials x 6.4 s of contact: 7,000
#: windows) 1000 epochs of the TDNN take about 2.5 minutes on one free CPU core, so the whole
#: reproduction (12 networks) fits a shared 2-core machine.
DEFAULT_TRAIN_STRIDE = 64
DEFAULT_EPOCHS = 1000
DEFAULT_BATCH_SIZE = 512
DEFAULT_LR = 1e-3
DEFAULT_THREADS = 1
#: Centred-framing padding of the spectral models (see :func:`model_feature_config`).
DEFAULT_PAD_MODE = 'reflect'
CACHE_DIRNAME = '.gfe_cache'
#: Bump when the window/label extraction changes, so that stale caches are not reused.
EXTRACTION_VERSION = 1


#: Label sources of ``gfe train --labels``: the reference sensor's force.z, or the wrist
#: sensor's own force.z zero-phase low-passed (trials recorded right after taring; see
#: ``docs/calibration.md``).
LABELS = ('reference', 'tared-sensor')
#: Zero-phase low-pass of the tared-sensor labels: 2nd-order Butterworth [Hz], run forwards
#: and backwards (``scipy.signal.filtfilt``; offline, so no lag).
TARED_LABEL_CUTOFF_HZ = 5.0
#: Steadiness band of the fused estimator (tuned on the Data1 training/validation split only;
#: see :data:`grinding_force_estimator.fusion.TUNED_STEADY_BAND_N`).
FUSED_STEADY_BAND_N = 0.45
#: Lowest contact gate of a fused model [N] (see :func:`fused_config`).
MIN_CONTACT_GATE_N = 0.3
#: In-air windows for ``air_level_n``: those ending in the last this-many ns before contact.
AIR_SPAN_NS = 1_000_000_000


def _progress(msg):
    print(msg, file=sys.stderr, flush=True)


# ----- trials and datasets ------------------------------------------------------------------
@dataclasses.dataclass
class Trial:
    """One trial, wrist and reference force on the wrist's sample grid.

    ``wrist`` [N] ``[shape=(n,)]`` wrist force.z; ``reference`` [N] ``[shape=(n,)]`` reference
    force.z interpolated onto the wrist stamps; ``stamps_ns`` ``[shape=(n,)]`` int64;
    ``contact_ns`` (start, end) of the contact phase [ns]; ``metadata`` the manifest entry's
    metadata (z_command_mm, seed, ...).
    """

    name: str
    split: str
    wrist: np.ndarray
    reference: np.ndarray
    stamps_ns: np.ndarray
    contact_ns: tuple
    metadata: dict = dataclasses.field(default_factory=dict)
    #: wrist force (x, y) [N] ``[shape=(n, 2)]`` (None: not loaded, e.g. synthetic trials)
    wrist_xy: np.ndarray = None

    @property
    def z_command_mm(self):
        """The trial's z position command relative to the contact point [mm] (or None)."""
        return self.metadata.get('z_command_mm')


def contact_end_indices(trial, window=512, stride=1):
    """Window end indices of ``trial``'s contact phase ``[shape=(m,)]`` int64.

    Indices ``i = window - 1 + stride * j`` with ``contact_ns[0] <= stamps_ns[i] <=
    contact_ns[1]``. The grid does not depend on the model, so every model is scored on the
    same samples.
    """
    if stride < 1:
        raise InputError(f'stride must be >= 1, got {stride}')
    n = trial.stamps_ns.shape[0]
    idx = np.arange(window - 1, n, stride, dtype=np.int64)
    if idx.size == 0:
        return idx
    t = trial.stamps_ns[idx]
    start, end = trial.contact_ns
    return idx[(t >= start) & (t <= end)]


def air_end_indices(trial, window=512, stride=1):
    """Window end indices before ``trial``'s contact phase ``[shape=(m,)]`` int64: the tool in
    the air, the touch-down and the force ramp (``gfe train --air-windows``).

    The same grid as :func:`contact_end_indices` (``window - 1 + stride * j``), stamps before
    ``contact_ns[0]``; labelled like every window with the reference force at its last sample
    (about 0 N in the air).
    """
    if stride < 1:
        raise InputError(f'stride must be >= 1, got {stride}')
    idx = np.arange(window - 1, trial.stamps_ns.shape[0], stride, dtype=np.int64)
    return idx[trial.stamps_ns[idx] < trial.contact_ns[0]]


def features_at(signal, end_indices, config, dtype=np.float32):
    """Features of the windows of ``signal`` ending at ``end_indices`` (an evenly spaced grid).

    ``end_indices`` must be increasing with a constant step (as from
    :func:`contact_end_indices`). Returns ``[shape=(m,) + config.shape]``.
    """
    end_indices = np.asarray(end_indices, dtype=np.int64)
    if end_indices.size == 0:
        return np.empty((0,) + config.shape, dtype=dtype)
    step = int(end_indices[1] - end_indices[0]) if end_indices.size > 1 else 1
    if end_indices.size > 1 and not np.all(np.diff(end_indices) == step):
        raise InputError('window end indices must be evenly spaced')
    first, last = int(end_indices[0]), int(end_indices[-1])
    if first < config.window - 1:
        raise InputError(f'window end index {first} is before the first full window '
                         f'({config.window - 1})')
    segment = signal[first - config.window + 1:last + 1]
    out = features_of_signal(segment, config, stride=step, dtype=dtype, workers=1)
    if out.shape[0] != end_indices.size:  # defensive: the grid and the view must agree
        raise InputError(f'expected {end_indices.size} windows, got {out.shape[0]}')
    return out


def manifest_path(data_dir):
    """``DIR/manifest.json``; raises :class:`InputError` naming a bad dataset directory."""
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise InputError(f'data dir {str(data_dir)!r} does not exist or is not a directory')
    path = data_dir / 'manifest.json'
    if not path.is_file():
        raise InputError(f'data dir {str(data_dir)!r} has no manifest.json (not a dataset)')
    return path


def manifest_hash(data_dir):
    """SHA-256 (hex) of ``DIR/manifest.json``: identifies a dataset's content."""
    return hashlib.sha256(manifest_path(data_dir).read_bytes()).hexdigest()


def read_manifest(data_dir):
    """The parsed manifest: ``{'settings': ..., 'trials': [entry, ...]}``.

    Raises :class:`InputError` for a missing or unparsable manifest or one without trials.
    """
    path = manifest_path(data_dir)
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f'manifest {str(path)!r} is not valid JSON: {exc}') from None
    trials = manifest.get('trials') if isinstance(manifest, dict) else None
    if not isinstance(trials, list) or not trials:
        raise InputError(f'manifest {str(path)!r} lists no trials (empty manifest)')
    return manifest


def _entry_fields(entry, path):
    if not isinstance(entry, dict):
        raise InputError(f'manifest {str(path)!r}: trial entry {entry!r} is not an object')
    meta = dict(entry.get('metadata') or {})
    for key, value in entry.items():
        if key != 'metadata':
            meta.setdefault(key, value)
    rel = entry.get('path')
    split = entry.get('split')
    contact = meta.get('contact_phase_ns')
    if not isinstance(rel, str) or split not in ('train', 'test'):
        raise InputError(f'manifest {str(path)!r}: trial entry needs "path" and "split" '
                         f'train/test, got path={rel!r} split={split!r}')
    if not (isinstance(contact, (list, tuple)) and len(contact) == 2):
        raise InputError(f'manifest {str(path)!r}: trial {rel!r} has no contact_phase_ns '
                         f'[start, end] (got {contact!r})')
    name = entry.get('name') or meta.get('name') or Path(rel).name
    return name, rel, split, (int(contact[0]), int(contact[1])), meta


def load_trial(bag_dir, name, split, contact_ns, metadata, wrench_topic=topics.WRIST,
               reference_topic=topics.REFERENCE, labels='reference', sample_rate_hz=None):
    """Read one trial bag into a :class:`Trial` (reference interpolated onto wrist stamps).

    The bag is read a chunk at a time (:func:`~grinding_force_estimator.io.bags.read_bag`):
    only the arrays are kept. ``labels='tared-sensor'`` needs no reference topic: the trial's
    ``reference`` is then :func:`tared_sensor_label` of the wrist force. ``sample_rate_hz``
    [Hz]: refuse a trial whose stamps are at another rate (more than 5 % off), naming it.
    """
    from grinding_force_estimator.io import bags
    if labels not in LABELS:
        raise ConfigError(f'labels={labels!r}: expected one of {LABELS}')
    need = (wrench_topic, reference_topic) if labels == 'reference' else (wrench_topic,)
    data = bags.read_bag(bag_dir, topics=need, require=need)
    wrist = data.series[wrench_topic]
    stamps = np.asarray(wrist.stamps_ns, dtype=np.int64)
    ref = data.series.get(reference_topic) if labels == 'reference' else None
    if stamps.size == 0 or (ref is not None and np.asarray(ref.stamps_ns).size == 0):
        raise InputError(f'trial bag {str(bag_dir)!r} has no wrench samples')
    for topic, series in ((wrench_topic, wrist), (reference_topic, ref)):
        if series is None:
            continue
        bad = series.non_finite_rows
        if bad.size:
            raise InputError(f'trial bag {str(bag_dir)!r}: topic {topic} has {bad.size} '
                             f'non-finite sample(s) (NaN or Inf), the first at stamp '
                             f'{int(series.stamps_ns[bad[0]])} ns; refusing the trial')
    if sample_rate_hz is not None:
        d = np.diff(stamps)
        d = d[d > 0]
        rate = 1e9 / float(np.median(d)) if d.size else float('nan')
        if not abs(rate - sample_rate_hz) <= 0.05 * sample_rate_hz:
            raise InputError(f'trial bag {str(bag_dir)!r}: the stream is at {rate:.1f} Hz but '
                             f'the model needs {sample_rate_hz:g} Hz: its spectrum cannot be '
                             'read at another rate; refusing the trial')
    wz = np.asarray(wrist.values, dtype=np.float64)[:, 2]
    if ref is not None:
        rs = np.asarray(ref.stamps_ns, dtype=np.int64)
        rz = np.asarray(ref.values, dtype=np.float64)[:, 2]
        t0 = stamps[0]
        label = np.interp((stamps - t0).astype(np.float64), (rs - t0).astype(np.float64), rz)
    else:
        label = tared_sensor_label(wz)
    wxy = np.asarray(wrist.values, dtype=np.float64)[:, :2]
    return Trial(name=name, split=split, wrist=wz, reference=label, stamps_ns=stamps,
                 contact_ns=contact_ns, metadata=metadata, wrist_xy=wxy)


def tared_sensor_label(wrist, sample_rate_hz=1000.0, cutoff_hz=TARED_LABEL_CUTOFF_HZ):
    """Labels from the wrist sensor itself: force.z [N] ``[shape=(n,)]`` zero-phase low-passed
    (2nd-order Butterworth at ``cutoff_hz``, forwards and backwards: ``filtfilt``).

    Valid as a label only in trials recorded right after taring in the air (the sensor's
    offset and drift are then small); see ``docs/calibration.md``.
    """
    from scipy.signal import butter, filtfilt
    wrist = np.asarray(wrist, dtype=np.float64)
    b, a = butter(2, cutoff_hz, fs=sample_rate_hz)
    if wrist.size <= 3 * max(len(a), len(b)):
        raise InputError(f'{wrist.size} samples are too few for the tared-sensor low-pass')
    return filtfilt(b, a, wrist)


def with_labels(trials, labels):
    """``trials`` with their ``reference`` replaced according to ``labels`` (see
    :data:`LABELS`); 'reference' returns them unchanged."""
    if labels not in LABELS:
        raise ConfigError(f'labels={labels!r}: expected one of {LABELS}')
    if labels == 'reference':
        return list(trials)
    return [dataclasses.replace(t, reference=tared_sensor_label(t.wrist)) for t in trials]


def manifest_labels(data_dir):
    """The label source a dataset was built for (``settings.labels`` of its manifest, as
    ``gfe dataset`` writes it), else ``'reference'``."""
    settings = read_manifest(data_dir).get('settings')
    labels = settings.get('labels') if isinstance(settings, dict) else None
    return labels if labels in LABELS else 'reference'


def load_trials(data_dir, split=None, limit=None, wrench_topic=topics.WRIST,
                reference_topic=topics.REFERENCE, labels=None, sample_rate_hz=None):
    """The trials of dataset ``data_dir`` (of ``split`` 'train'/'test' if given), in manifest
    order; ``limit`` keeps at most that many. ``wrench_topic``/``reference_topic``: the
    topics in the trial bags; ``labels``: :data:`LABELS` (None: :func:`manifest_labels`);
    ``sample_rate_hz``: refuse trials at another rate (:func:`load_trial`). Raises
    :class:`InputError` for a bad data dir, an empty manifest or no trial of ``split``."""
    data_dir = Path(data_dir)
    manifest = read_manifest(data_dir)
    labels = labels or manifest_labels(data_dir)
    path = data_dir / 'manifest.json'
    trials = []
    for entry in manifest['trials']:
        name, rel, sp, contact, meta = _entry_fields(entry, path)
        if split is not None and sp != split:
            continue
        trials.append(load_trial(data_dir / rel, name, sp, contact, meta, wrench_topic,
                                 reference_topic, labels, sample_rate_hz))
        if limit is not None and len(trials) >= limit:
            break
    if not trials:
        raise InputError(f'data dir {str(data_dir)!r} has no {split or "any"} trials')
    return trials


def split_validation(trials, per_group=1, min_group=5):
    """Split training trials into (train, val): the last ``per_group`` trials (in order) of
    every z-command group with at least ``min_group`` trials go to validation."""
    groups = {}
    for i, trial in enumerate(trials):
        groups.setdefault(trial.z_command_mm, []).append(i)
    val = set()
    for members in groups.values():
        if len(members) >= min_group:
            val.update(members[-per_group:])
    return ([t for i, t in enumerate(trials) if i not in val],
            [t for i, t in enumerate(trials) if i in val])


# ----- window sets ---------------------------------------------------------------------------
@dataclasses.dataclass
class WindowSet:
    """Features, labels and provenance of contact-phase windows.

    ``x`` ``[shape=(m,) + feature shape]`` float32; ``y`` [N] ``[shape=(m,)]`` float32 labels;
    ``trial`` ``[shape=(m,)]`` int index into ``names``; ``end`` window end sample indices.
    """

    x: np.ndarray
    y: np.ndarray
    trial: np.ndarray
    end: np.ndarray
    names: list

    def __len__(self):
        return int(self.y.shape[0])


def window_set(trials, config, stride, air=False):
    """:class:`WindowSet` of every contact-phase window of ``trials`` at ``stride``; with
    ``air`` also the windows before the contact phase (:func:`air_end_indices`)."""
    xs, ys, ts, es = [], [], [], []
    for i, trial in enumerate(trials):
        groups = [contact_end_indices(trial, config.window, stride)]
        if air:
            groups.insert(0, air_end_indices(trial, config.window, stride))
        for end in groups:
            if end.size == 0:
                continue
            xs.append(features_at(trial.wrist, end, config))
            ys.append(trial.reference[end].astype(np.float32))
            ts.append(np.full(end.size, i, dtype=np.int32))
            es.append(end)
    if not xs:
        return WindowSet(np.empty((0,) + config.shape, np.float32), np.empty(0, np.float32),
                         np.empty(0, np.int32), np.empty(0, np.int64), [t.name for t in trials])
    return WindowSet(np.concatenate(xs), np.concatenate(ys), np.concatenate(ts),
                     np.concatenate(es), [t.name for t in trials])


def _cache_key(mhash, config, stride, names, labels='reference', air=False):
    key = {'manifest': mhash, 'config': config.to_dict(), 'stride': stride,
           'trials': names, 'version': EXTRACTION_VERSION}
    if labels != 'reference':   # reference keys unchanged: existing caches stay valid
        key['labels'] = labels
    if air:
        key['air'] = True
    blob = json.dumps(key, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def cached_window_set(data_dir, trials, config, stride, cache=True, labels='reference',
                      air=False):
    """:func:`window_set`, cached as ``DIR/.gfe_cache/windows-<key>.npz`` (key: manifest hash,
    feature config, stride, trial names, label source ``labels``: the trials' ``reference``
    must hold those labels, and ``air``). An unwritable dataset dir just skips the cache."""
    if not cache or data_dir is None:
        return window_set(trials, config, stride, air)
    names = [t.name for t in trials]
    key = _cache_key(manifest_hash(data_dir), config, stride, names, labels, air)
    path = Path(data_dir) / CACHE_DIRNAME / f'windows-{key}.npz'
    if path.is_file():
        try:
            with np.load(path) as z:
                return WindowSet(z['x'], z['y'], z['trial'], z['end'], names)
        except (OSError, ValueError, KeyError):
            pass  # corrupt cache: recompute
    ws = window_set(trials, config, stride, air)
    try:
        path.parent.mkdir(exist_ok=True)
        tmp = path.with_name(f'.{path.name}.tmp-{os.getpid()}.npz')
        np.savez(tmp, x=ws.x, y=ws.y, trial=ws.trial, end=ws.end)
        os.replace(tmp, path)
    except OSError:
        pass
    return ws


# ----- the training loop ---------------------------------------------------------------------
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


#: The recipe that reads the frequency-force law at untrained forces (issue 13,
#: docs/calibration.md): the spectral shift, 300 epochs (held-out error lowest at 200-300).
LAW_OPTIONS = {'shift_bands': 3.0}
LAW_EPOCHS = 300
#: The optional training options of :func:`train_arrays` and their defaults (issue 13).
TRAIN_OPTIONS = {'normalisation': 'channel', 'weight_decay': 0.0, 'band_smoothness': 0.0,
                 'shift_bands': 0.0, 'gain_augment': 0.0, 'early_stopping': False}


def train_arrays(kind, config, x, y, x_val=None, y_val=None, epochs=DEFAULT_EPOCHS, seed=0,
                 batch_size=DEFAULT_BATCH_SIZE, lr=DEFAULT_LR, threads=DEFAULT_THREADS,
                 progress=_progress, name=None, report_every=None, normalisation='channel',
                 weight_decay=0.0, band_smoothness=0.0, shift_bands=0.0, gain_augment=0.0,
                 early_stopping=False):
    """Train a model of ``kind`` on features ``x`` ``[shape=(m,) + config.shape]`` and labels
    ``y`` [N] ``[shape=(m,)]``; returns ``(estimator, info)``.

    Options against memorised levels (issue 13; :mod:`grinding_force_estimator.augment`; the
    defaults train exactly as before): ``normalisation`` 'channel' (mean/std per feature
    channel) or 'global' (one mean/std for all); ``weight_decay`` (AdamW's decoupled decay
    instead of Adam when > 0); ``band_smoothness``: weight of the first-layer band-smoothness
    penalty (:func:`augment.band_smoothness`); ``shift_bands``: random log-mel band shift up to
    this many bands with the label moved along the fitted law (:class:`augment.SpectralShift`,
    log-mel models); ``gain_augment``: random additive log power up to this; ``early_stopping``:
    keep the weights of the validation checkpoint (every ``report_every`` epochs) with the
    lowest validation RMSE (needs ``x_val``).

    ``estimator`` is a fresh :class:`Estimator` holding the trained weights (numpy inference
    ready); ``info`` has train/val RMSE [N], the loss curve, the parameter count and the wall
    time [s]. ``lpf`` needs no training and is returned as is.
    """
    t_start = time.perf_counter()
    if kind not in KINDS:
        raise ConfigError(f'unknown model kind {kind!r}; expected one of {KINDS}')
    meta = {'name': name or kind}
    if kind == 'lpf':
        est = Estimator('lpf', config, meta=meta)
        info = {'wall_time_s': time.perf_counter() - t_start, 'parameters': 0}
        if len(y):
            info['train_rmse'] = None
        return est, info
    for label, value, low in (('epochs', epochs, 1), ('batch_size', batch_size, 1),
                              ('threads', threads, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ConfigError(f'{label}={value!r}: must be an integer >= {low}')
    if not (isinstance(lr, (int, float)) and math.isfinite(lr) and lr > 0):
        raise ConfigError(f'lr={lr!r}: must be a finite number > 0')
    x = np.asarray(x, dtype=np.float32)
    y = np.asarray(y, dtype=np.float32)
    if x.shape[0] == 0:
        raise InputError(f'no training windows for model {kind!r} (no contact-phase windows)')
    if x.shape[1:] != tuple(config.shape) or y.shape != (x.shape[0],):
        raise InputError(f'training arrays have shapes {x.shape}, {y.shape}; expected '
                         f'(m,) + {config.shape} and (m,)')
    import torch
    torch.set_num_threads(threads)
    if normalisation not in ('channel', 'global'):
        raise ConfigError(f"normalisation={normalisation!r}: expected 'channel' or 'global'")
    for label, value in (('weight_decay', weight_decay), ('band_smoothness', band_smoothness)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value) or value < 0:
            raise ConfigError(f'{label}={value!r}: must be a finite number >= 0')
    if (shift_bands or gain_augment) and config.representation != 'ms':
        raise ConfigError(f'shift_bands/gain_augment apply to log-mel models, not {kind!r}')
    norm = fit_normalisation(x, y, raw=config.representation == 'raw'
                             or normalisation == 'global')
    from grinding_force_estimator.network import build_network, count_parameters, weights_of
    arch = default_arch(kind, config.shape)
    torch.manual_seed(seed)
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

    if weight_decay > 0:
        opt = torch.optim.AdamW(net.parameters(), lr=lr, weight_decay=weight_decay)
    else:
        opt = torch.optim.Adam(net.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(seed)
    from grinding_force_estimator import augment
    from grinding_force_estimator.features import band_edges_hz
    centres = band_edges_hz(config)[config.kept_bands, 1] if shift_bands else None
    aug = augment.SpectralShift(shift_bands, augment.law_fit(x, y, centres) if shift_bands
                                else None, centres, gain_augment, seed)
    if aug.active:
        x_raw, y_raw = torch.from_numpy(x), torch.from_numpy(y)
        if shift_bands:
            aug.set_bands(augment.dominant_band(x, augment.first_band(centres)))
    if early_stopping and not has_val:
        raise ConfigError('early_stopping needs validation windows (x_val, y_val)')
    best = (math.inf, None, 0)
    m = xt.shape[0]
    report_every = report_every or max(1, epochs // 20)
    curve = []
    net.train()
    label = name or kind
    for epoch in range(1, epochs + 1):
        perm = torch.randperm(m, generator=gen)
        total = 0.0
        for i in range(0, m, batch_size):
            idx = perm[i:i + batch_size]
            opt.zero_grad(set_to_none=True)
            if aug.active:
                xb, yb = aug.batch(x_raw, y_raw, idx)
                xb, yb = (xb - mean) * scale, (yb - norm.label_mean) / norm.label_std
            else:
                xb, yb = xt[idx], yt[idx]
            loss = torch.nn.functional.mse_loss(net(xb)[:, 0], yb)
            total += loss.item() * idx.numel()
            if band_smoothness:
                loss = loss + band_smoothness * augment.band_smoothness(net, config.shape)
            loss.backward()
            opt.step()
        if epoch % report_every == 0 or epoch == epochs:
            train_rmse_n = math.sqrt(total / m) * norm.label_std
            point = {'epoch': epoch, 'train_rmse_batch': train_rmse_n}
            if has_val:
                point['val_rmse'] = _rmse(predict(xv), yv)
                if early_stopping and point['val_rmse'] < best[0]:
                    best = (point['val_rmse'], {k: v.detach().clone()
                                                for k, v in net.state_dict().items()}, epoch)
            curve.append(point)
            elapsed = time.perf_counter() - t_start
            eta = elapsed / epoch * (epochs - epoch)
            val_txt = f' val RMSE {point["val_rmse"]:.3f} N' if has_val else ''
            progress(f'[train {label}] epoch {epoch}/{epochs} train RMSE {train_rmse_n:.3f} N'
                     f'{val_txt} ({elapsed:.0f} s, ETA {eta:.0f} s)')
    if early_stopping and best[1] is not None:
        net.load_state_dict(best[1])
    net.eval()
    est = Estimator(kind, config, weights_of(net), norm, meta=dict(meta), arch=arch)
    info = {'train_rmse': _rmse(est.predict_features(x), y),
            'best_epoch': best[2] if early_stopping else None,
            'val_rmse': _rmse(est.predict_features(x_val), y_val) if has_val else None,
            'curve': curve, 'parameters': count_parameters(net),
            'wall_time_s': time.perf_counter() - t_start}
    return est, info


def model_feature_config(kind, drop_low=None, pad_mode=DEFAULT_PAD_MODE):
    """Feature config of ``kind``: the paper's settings, ``drop_low`` lowest mel bands removed
    if given, and centred-framing padding ``pad_mode`` for the spectral kinds.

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
    if drop_low is not None:
        if isinstance(drop_low, bool) or not isinstance(drop_low, int) or drop_low < 0:
            raise ConfigError(f'drop_low={drop_low!r}: must be an integer >= 0')
        if feature_config_for(kind).representation not in ('ms', 'stft'):
            raise ConfigError(f'drop_low applies to mel/STFT models, not {kind!r}')
        overrides['drop_low'] = drop_low
    return feature_config_for(kind, **overrides)


def training_extras(est, trials, ws, config, stride):
    """Training-data facts a model file records for the fused gate and the validity checks.

    ``label_min_n`` / ``label_max_n`` [N]: range of the training labels ``ws.y``;
    ``spindle_hz_range`` [Hz]: 1st-99th percentile of
    :func:`grinding_force_estimator.diagnosis.dominant_frequency_hz` over the training windows
    (log-mel models only); ``lateral_max_n`` [N]: 99th percentile of the 5 Hz low-passed wrist
    ``|(fx, fy)|`` over the training contact phases (when the trials carry ``wrist_xy``);
    ``air_level_n`` [N]: the network's median output on the in-air windows ending in the
    :data:`AIR_SPAN_NS` before contact (``metadata['contact_start_ns']``, else the contact
    phase's start; log-mel models only). Missing facts are None.
    """
    from grinding_force_estimator.diagnosis import dominant_frequency_hz
    out = {'label_min_n': None, 'label_max_n': None, 'spindle_hz_range': None,
           'lateral_max_n': None, 'air_level_n': None}
    if len(ws):
        out['label_min_n'] = float(np.min(ws.y))
        out['label_max_n'] = float(np.max(ws.y))
    ms = config.representation == 'ms'
    if ms and len(ws):
        f = dominant_frequency_hz(ws.x, config)
        out['spindle_hz_range'] = [float(np.percentile(f, 1)), float(np.percentile(f, 99))]
    lateral = []
    for t in trials:
        if t.wrist_xy is None:
            continue
        lp = LowPassFilter(5.0, config.sample_rate_hz).filter(np.hypot(t.wrist_xy[:, 0],
                                                                       t.wrist_xy[:, 1]))
        inside = (t.stamps_ns >= t.contact_ns[0]) & (t.stamps_ns <= t.contact_ns[1])
        lateral.append(lp[inside])
    if lateral and sum(x.size for x in lateral):
        out['lateral_max_n'] = float(np.percentile(np.concatenate(lateral), 99))
    if ms and getattr(est, 'forward', None) is not None:
        air = []
        for t in trials:
            start = t.metadata.get('contact_start_ns') or t.contact_ns[0]
            idx = np.arange(config.window - 1, t.stamps_ns.size, stride, dtype=np.int64)
            idx = idx[(t.stamps_ns[idx] >= start - AIR_SPAN_NS) & (t.stamps_ns[idx] < start)]
            if idx.size:
                air.append(est.predict_features(features_at(t.wrist, idx, config,
                                                            dtype=np.float64)))
        if air:
            out['air_level_n'] = float(np.median(np.concatenate(air)))
    return out


def fused_config(extras, sample_rate_hz=1000.0):
    """The :class:`FusionConfig` of a fused model from its training facts ``extras``
    (:func:`training_extras` plus the MS model's ``val_rmse`` and ``label_p1_n``).

    :func:`grinding_force_estimator.fusion.config_from_training` (force range of the training
    labels, offset deadband from the validation RMSE, tuned steadiness and settling), with the
    contact gate ``max(0.5, air_level_n + 0.3)``, but at most the 1st percentile of the
    training labels (and at least :data:`MIN_CONTACT_GATE_N`), so that every trained force
    level can teach the bias (a contact-only network reads about 1.1 N in the air on Data1,
    above the lowest trained force, 0.5 N: a gate above it never opens in the 0.5 N trials).
    """
    from grinding_force_estimator.fusion import config_from_training
    threshold = 0.5
    if extras.get('air_level_n') is not None:
        threshold = max(0.5, extras['air_level_n'] + 0.3)
    if extras.get('label_p1_n') is not None:
        threshold = max(MIN_CONTACT_GATE_N, min(threshold, extras['label_p1_n']))
    return config_from_training(extras, sample_rate_hz, contact_threshold_n=threshold)


def fuse(ms_est, data_dir, trials=None, stride=DEFAULT_TRAIN_STRIDE, cache=True,
         validation=True, labels=None, progress=_progress):
    """A fused model around the trained CNN+MS estimator ``ms_est`` (kind 'cnn_ms', e.g. from
    ``gfe train --model fused --from FILE``): the training facts of :func:`training_extras`
    are computed from the training trials of ``data_dir`` (preloaded ``trials``, else read) and
    recorded; returns ``(fused estimator, training metadata)``."""
    t_start = time.perf_counter()
    if ms_est.kind != 'cnn_ms':
        raise ConfigError(f'a fused model wraps a cnn_ms model, not {ms_est.kind!r}')
    base = dict(ms_est.meta.get('training') or {})
    labels = labels or base.get('labels', 'reference')
    if trials is None:
        trials = load_trials(data_dir, split='train')
    train_trials = split_validation(trials)[0] if validation else list(trials)
    train_trials = with_labels(train_trials, labels)
    config = ms_est.feature_config
    ws = cached_window_set(data_dir, train_trials, config, stride, cache, labels)
    extras = training_extras(ms_est, train_trials, ws, config, stride)
    extras['label_p1_n'] = float(np.percentile(ws.y, 1)) if len(ws) else None
    fusion = fused_config(dict(extras, val_rmse=base.get('val_rmse'),
                               air_windows=base.get('air_windows')), config.sample_rate_hz)
    fused = make_fused(ms_est, fusion)
    training = dict(base, **extras, kind='fused', ms_kind='cnn_ms', labels=labels,
                    fusion=fusion.to_dict(),
                    fuse_wall_time_s=time.perf_counter() - t_start)
    training.setdefault('manifest_sha256', manifest_hash(data_dir))
    fused.meta['training'] = training
    progress(f'[train fused] contact gate {fusion.contact_threshold_n:.2f} N (air level '
             f'{_fmt_n(extras["air_level_n"])}), force range '
             f'[{fusion.force_min_n:.2f}, {fusion.force_max_n:.2f}] N')
    return fused, training


def _fmt_n(x):
    return '-' if x is None else f'{x:.2f} N'


def train_on_dataset(data_dir, kind, drop_low=None, epochs=DEFAULT_EPOCHS, seed=0,
                     batch_size=DEFAULT_BATCH_SIZE, lr=DEFAULT_LR, stride=DEFAULT_TRAIN_STRIDE,
                     threads=DEFAULT_THREADS, validation=True, cache=True, trials=None,
                     progress=_progress, name=None, pad_mode=DEFAULT_PAD_MODE,
                     labels='reference', from_model=None, air_windows=False, air_data=None,
                     **options):
    """Train ``kind`` on the training trials of dataset ``data_dir``; returns
    ``(estimator, training_metadata)``, the metadata being what the model file records.

    ``trials``: preloaded training trials (else read from the bags). ``labels``: one of
    :data:`LABELS` ('tared-sensor': the wrist force.z zero-phase low-passed, see
    :func:`tared_sensor_label`). ``kind='fused'`` trains the CNN+MS network exactly as
    'cnn_ms' (or takes the trained cnn_ms model file ``from_model``) and wraps it with
    :func:`fuse`. Raises :class:`InputError` when the data dir is bad or there are no
    contact-phase windows. ``air_windows``: also train on the windows before the contact phase
    (:func:`air_end_indices`: the tool in the air, the touch-down and the ramp, labelled with
    the reference force, ~0 N in the air), so that the network reads about 0 N in the air
    instead of extrapolating; validation and the training facts stay on contact windows.
    ``air_data``: a dataset of in-air recordings (e.g. ``reproduce.air_dataset``: the tool
    moving in the air, spindle on) whose every window is added as well (implies
    ``air_windows``). ``options``: the training options of :func:`train_arrays` (see
    :data:`TRAIN_OPTIONS`; recorded in the metadata as ``train_options``).
    """
    t_start = time.perf_counter()
    unknown = sorted(set(options) - set(TRAIN_OPTIONS))
    if unknown:
        raise ConfigError(f'unknown training option(s) {unknown}; known: {sorted(TRAIN_OPTIONS)}')
    if labels not in LABELS:
        raise ConfigError(f'labels={labels!r}: expected one of {LABELS}')
    if kind == 'fused':
        if trials is None:
            trials = load_trials(data_dir, split='train')
        if from_model is not None:
            from grinding_force_estimator.model_file import load_model
            ms_est = load_model(from_model)
            if ms_est.kind != 'cnn_ms':
                raise ConfigError(f'--from {str(from_model)!r} is a {ms_est.kind!r} model; a '
                                  'fused model wraps a cnn_ms model')
            ms_est.meta.setdefault('training', {})['from_model'] = str(Path(from_model)
                                                                      .resolve())
        else:
            ms_est, _ = train_on_dataset(
                data_dir, 'cnn_ms', drop_low, epochs, seed, batch_size, lr, stride, threads,
                validation, cache, trials, progress, name, pad_mode, labels,
                air_windows=air_windows, air_data=air_data, **options)
        fused, training = fuse(ms_est, data_dir, trials, stride, cache, validation,
                               None if from_model is not None else labels, progress)
        training['wall_time_s'] = time.perf_counter() - t_start
        return fused, training
    if from_model is not None:
        raise ConfigError('--from applies to --model fused only')
    air_windows = bool(air_windows or air_data is not None)
    if air_windows and (kind == 'lpf' or feature_config_for(kind).representation == 'raw'):
        raise ConfigError(f'air_windows applies to the spectral models, not {kind!r}')
    config = model_feature_config(kind, drop_low, pad_mode)
    if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
        raise ConfigError(f'stride={stride!r}: must be an integer >= 1')
    mhash = manifest_hash(data_dir)
    if trials is None:
        trials = load_trials(data_dir, split='train')
    train_trials, val_trials = split_validation(trials) if validation else (trials, [])
    train_trials = with_labels(train_trials, labels)
    val_trials = with_labels(val_trials, labels)
    if kind == 'lpf':  # nothing to fit: only check that there is something to filter
        n = sum(contact_end_indices(t, config.window, stride).size for t in train_trials)
        ws = WindowSet(np.empty((n, 0), np.float32), np.zeros(n, np.float32),
                       np.zeros(n, np.int32), np.zeros(n, np.int64), [])
    else:
        ws = cached_window_set(data_dir, train_trials, config, stride, cache, labels)
        wa = cached_window_set(data_dir, train_trials, config, stride, cache, labels,
                               air=True) if air_windows else ws
    if len(ws) == 0:
        raise InputError(f'data dir {str(data_dir)!r}: no contact-phase windows in the '
                         f'{len(train_trials)} training trials (window {config.window}, '
                         f'stride {stride})')
    wv = cached_window_set(data_dir, val_trials, config, stride, cache, labels) \
        if val_trials and kind != 'lpf' else None
    air_n = len(wa) - len(ws) if air_windows else 0
    air_extra = 0
    if air_data is not None:
        air_trials = with_labels(load_trials(air_data, split='train'), labels)
        wd = cached_window_set(air_data, air_trials, config, stride, cache, labels, air=True)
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
             f'(stride {stride}), features {config.shape}, labels {labels}')
    xt, yt = (wa.x, wa.y) if air_windows else (ws.x, ws.y)
    est, info = train_arrays(kind, config, xt, yt, wv.x if wv else None,
                             wv.y if wv else None, epochs=epochs, seed=seed,
                             batch_size=batch_size, lr=lr, threads=threads, progress=progress,
                             name=name, **(options if kind != 'lpf' else {}))
    import torch
    training = {
        'data_dir': str(Path(data_dir).resolve()), 'manifest_sha256': mhash,
        'kind': kind, 'drop_low': config.drop_low, 'pad_mode': config.pad_mode,
        'epochs': epochs if kind != 'lpf' else 0,
        'seed': seed, 'batch_size': batch_size, 'lr': lr, 'optimizer': 'Adam', 'loss': 'MSE',
        'stride': stride, 'threads': threads, 'torch_version': torch.__version__,
        'labels': labels,
        'label': ('reference force.z at the window\'s last sample' if labels == 'reference'
                  else 'wrist force.z, zero-phase 5 Hz low-pass, at the window\'s last sample'),
        'train_trials': [t.name for t in train_trials],
        'val_trials': [t.name for t in val_trials],
        'train_windows': len(ws) + air_n, 'val_windows': len(wv) if wv else 0,
        'air_windows': bool(air_windows), 'air_train_windows': air_n,
        'air_data': None if air_data is None else str(Path(air_data).resolve()),
        'air_data_sha256': None if air_data is None else manifest_hash(air_data),
        'air_data_windows': air_extra,
        'train_rmse': info.get('train_rmse'), 'val_rmse': info.get('val_rmse'),
        'parameters': info.get('parameters', 0), 'curve': info.get('curve', []),
        'train_wall_time_s': info['wall_time_s'],
    }
    if options:
        training['train_options'] = dict(options)
        training['best_epoch'] = info.get('best_epoch')
    if kind != 'lpf':
        training.update(training_extras(est, train_trials, ws, config, stride))
    training['wall_time_s'] = time.perf_counter() - t_start
    est.meta['training'] = training
    return est, training


def save_trained(est, training, out):
    """Write the model file (atomic); returns its path."""
    try:
        return est.save(out, training=training)
    except OSError as exc:
        raise GfeError(f'cannot write model file {str(out)!r}: {exc}') from None


def synthetic_trial(name='synthetic', seconds=6.0, force_n=2.0, offset_n=0.0, seed=0,
                    split='train', sample_rate_hz=1000.0):
    """A synthetic trial for tests and sanity checks (no simulator needed).

    The reference force [N] steps from 0 to about ``force_n`` at 1 s with slow wander; the wrist
    signal is the force plus ``offset_n`` and a slow drift, plus a 0.3 N vibration whose
    frequency falls 40 Hz/N from 315 Hz with the force (lagged by a 0.18 s time constant), plus
    0.05 N noise. Contact phase: 1.0 s to the end.
    """
    rng = np.random.default_rng(seed)
    n = int(seconds * sample_rate_hz)
    t = np.arange(n) / sample_rate_hz
    wander = np.cumsum(rng.normal(0.0, 0.02, n))
    wander -= np.linspace(0.0, wander[-1], n)
    force = np.where(t >= 1.0, force_n + 0.6 * np.sin(2 * np.pi * 0.4 * t + seed) + wander, 0.0)
    force = np.clip(force, 0.0, None)
    a = math.exp(-1.0 / (0.18 * sample_rate_hz))
    from scipy.signal import lfilter
    lagged = lfilter([1 - a], [1, -a], force)
    freq = 315.0 - 40.0 * lagged
    phase = 2 * np.pi * np.cumsum(freq) / sample_rate_hz
    drift = 0.3 * (1 - np.exp(-t / 3.0)) * rng.choice([-1.0, 1.0])
    wrist = force + offset_n + drift + 0.3 * np.sin(phase) + rng.normal(0.0, 0.05, n)
    stamps = (np.arange(n) * (1e9 / sample_rate_hz)).astype(np.int64)
    return Trial(name=name, split=split, wrist=wrist, reference=force, stamps_ns=stamps,
                 contact_ns=(int(1e9), int(stamps[-1])),
                 metadata={'z_command_mm': float(force_n), 'seed': seed})


def write_synthetic_dataset(out_dir, n_train=4, n_test=2, seconds=4.0, offset_n=0.0, seed=0):
    """Write a small dataset of :func:`synthetic_trial` bags (``DIR/manifest.json`` and
    ``DIR/{train,test}/<trial>/``), in the simulator's layout; for tests. Returns the Path."""
    from grinding_force_estimator.io import bags
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    entries = []
    for split, count, base in (('train', n_train, 0), ('test', n_test, 1000)):
        for i in range(count):
            name = f'{split}_{i:03d}'
            trial = synthetic_trial(name, seconds=seconds, force_n=1.0 + i % 4,
                                    offset_n=offset_n if split == 'test' else 0.0,
                                    seed=seed + base + i, split=split)
            zeros = np.zeros((trial.wrist.size, 6))
            w, r = zeros.copy(), zeros.copy()
            w[:, 2], r[:, 2] = trial.wrist, trial.reference
            meta = {'z_command_mm': float(i % 4), 'seed': seed + base + i,
                    'contact_phase_ns': list(trial.contact_ns)}
            (out_dir / split).mkdir(exist_ok=True)
            bags.write_bag(out_dir / split / name, {
                topics.WRIST: bags.WrenchSeries(trial.stamps_ns, w, 'ft_sensor'),
                topics.REFERENCE: bags.WrenchSeries(trial.stamps_ns, r, 'worktable')},
                metadata=meta, overwrite=True)
            entries.append({'name': name, 'path': f'{split}/{name}', 'split': split,
                            'metadata': meta})
    (out_dir / 'manifest.json').write_text(json.dumps(
        {'settings': {'synthetic': True, 'seed': seed, 'offset_n': offset_n},
         'trials': entries}, indent=1))
    return out_dir
