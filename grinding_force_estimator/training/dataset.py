"""Datasets and trials: the manifest, one trial's signals, splits and labels (numpy; no torch).

A dataset directory is ``DIR/manifest.json`` + ``DIR/{train,test}/<trial>/`` rosbag2 bags
(written by ``gfe simulate`` or ``gfe dataset``; see ``docs/DEVELOPING.md``). Per trial:

* input: the wrist ``force.z`` [N] (the wrench topic, default :data:`topics.WRIST`), one sample
  per period of the model;
* label: the reference ``force.z`` [N] (:data:`topics.REFERENCE`) at the **last sample of the
  window** (linearly interpolated onto the wrist stamps), the online-honest alignment: an
  estimate made at sample ``i`` from samples ``i - 511 .. i`` is scored against the true force
  at ``i``, so the estimator's lag is part of its error; or, without a reference sensor, the
  tared wrist force itself zero-phase low-passed (``labels='tared-sensor'``);
* the contact phase ``contact_phase_ns: [start, end]`` of the manifest entry: the windows
  training and evaluation use (:func:`contact_end_indices`).
"""

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

from grinding_force_estimator.errors import ConfigError, InputError
from grinding_force_estimator.estimator.feature_config import SAMPLE_RATE_HZ, WINDOW
from grinding_force_estimator.estimator.filters import FT_LOWPASS_HZ
from grinding_force_estimator.io import topics


#: Label sources of ``gfe train --labels`` (the first is the default): the reference sensor's
#: force.z, or the wrist sensor's own force.z zero-phase low-passed (trials recorded right
#: after taring; see ``docs/calibration.md``).
LABELS = ('reference', 'tared-sensor')


#: Zero-phase low-pass of the tared-sensor labels: 2nd-order Butterworth [Hz], run forwards
#: and backwards (``scipy.signal.filtfilt``; offline, so no lag).
TARED_LABEL_CUTOFF_HZ = FT_LOWPASS_HZ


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


def contact_end_indices(trial, window=WINDOW, stride=1):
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


def air_end_indices(trial, window=WINDOW, stride=1):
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


def entry_fields(entry, path):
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
               reference_topic=topics.REFERENCE, labels=LABELS[0], sample_rate_hz=None):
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


def tared_sensor_label(wrist, sample_rate_hz=SAMPLE_RATE_HZ, cutoff_hz=TARED_LABEL_CUTOFF_HZ):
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
        name, rel, sp, contact, meta = entry_fields(entry, path)
        if split is not None and sp != split:
            continue
        trials.append(load_trial(data_dir / rel, name, sp, contact, meta, wrench_topic,
                                 reference_topic, labels, sample_rate_hz))
        if limit is not None and len(trials) >= limit:
            break
    if not trials:
        raise InputError(f'data dir {str(data_dir)!r} has no {split or "any"} trials')
    return trials


def trial_entries(data_dir, split=None):
    """The manifest's trials (of ``split`` if given) as :class:`Trial` records without signals
    (``name``, ``split``, ``contact_ns``, ``metadata``): what evaluation needs to group its
    per-trial metrics, without reading a bag."""
    path = Path(data_dir) / 'manifest.json'
    out = []
    for entry in read_manifest(data_dir)['trials']:
        name, _, sp, contact, meta = entry_fields(entry, path)
        if split is None or sp == split:
            out.append(Trial(name, sp, None, None, None, contact, meta))
    return out


def split_validation(trials, per_group=None, min_group=5):
    """Split training trials into (train, val): the last ``per_group`` trials (in order) of
    every z-command group with at least ``min_group`` trials go to validation (default
    ``per_group``: a tenth of the group, at least one: one of Data1's 15 trials per z command,
    8 of the 80 calibration trials, which all share z 0 under force control; one trial was too
    few to tell the model's error, which sets the fused estimator's offset deadband)."""
    groups = {}
    for i, trial in enumerate(trials):
        groups.setdefault(trial.z_command_mm, []).append(i)
    val = set()
    for members in groups.values():
        if len(members) >= min_group:
            k = max(1, len(members) // 10) if per_group is None else per_group
            val.update(members[-k:])
    return ([t for i, t in enumerate(trials) if i not in val],
            [t for i, t in enumerate(trials) if i in val])
