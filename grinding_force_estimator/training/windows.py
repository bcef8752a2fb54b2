"""Training windows: the features of a trial's contact-phase windows, cached per dataset.

Features are computed once per (dataset, feature config, stride, split, label source) and
cached as ``.npz`` in ``DIR/.gfe_cache/``, keyed by the manifest hash, the feature config, the
trial names and a hash of the trials' signals (so another wrench topic or label source is
another key), so repeated trainings (the ablations, the reproduction) pay for them once.
"""

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

from grinding_force_estimator.training.dataset import (LABELS, air_end_indices,
                                                      contact_end_indices, manifest_hash)
from grinding_force_estimator.errors import InputError
from grinding_force_estimator.estimator.features import features_of_signal
from grinding_force_estimator.io import atomic

#: Training stride [samples]: one window every 64 ms of contact phase (neighbours overlap by
#: 448 of 512 samples). With the full Data1 (70 training trials x 6.4 s of contact: 7,000
#: windows) 1000 epochs of the TDNN take about 2.5 minutes on one free CPU core.
DEFAULT_TRAIN_STRIDE = 64

CACHE_DIRNAME = '.gfe_cache'


#: Bump when the window/label extraction changes, so that stale caches are not reused.
EXTRACTION_VERSION = 2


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


def _cache_key(mhash, config, stride, trials, labels=LABELS[0], air=False):
    """The cache key: manifest, feature config, stride, trial names, a hash of the trials'
    signals and labels (another wrench topic or label source is another key), ``air``."""
    signals = hashlib.sha256()
    for t in trials:
        signals.update(np.ascontiguousarray(t.wrist).tobytes())
        signals.update(np.ascontiguousarray(t.reference).tobytes())
    key = {'manifest': mhash, 'config': config.to_dict(), 'stride': stride,
           'trials': [t.name for t in trials], 'signals': signals.hexdigest(),
           'labels': labels, 'air': bool(air), 'version': EXTRACTION_VERSION}
    blob = json.dumps(key, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def cached_window_set(data_dir, trials, config, stride, cache=True, labels=LABELS[0],
                      air=False):
    """:func:`window_set`, cached as ``DIR/.gfe_cache/windows-<key>.npz`` (key: manifest hash,
    feature config, stride, trial names, label source ``labels``: the trials' ``reference``
    must hold those labels, and ``air``). An unwritable dataset dir just skips the cache."""
    if not cache or data_dir is None:
        return window_set(trials, config, stride, air)
    names = [t.name for t in trials]
    key = _cache_key(manifest_hash(data_dir), config, stride, trials, labels, air)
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
        atomic.save_npz(path, x=ws.x, y=ws.y, trial=ws.trial, end=ws.end)
    except OSError:
        pass
    return ws
