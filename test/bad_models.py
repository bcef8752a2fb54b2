"""Model files that must be refused, and estimators of every kind with normalised inputs, for the
model-file, runtime and reliability tests.

Format 2 (numpy) files are broken by rewriting their members; format 1 (torch) files are
written with ``torch.save`` in the layout earlier releases wrote. Pickle payloads create a
marker file when unpickled, so a test can prove they never ran.
"""

import io
import json
import os
import pickle
import zipfile

import numpy as np

from grinding_force_estimator.estimator.forward import Normalisation
from grinding_force_estimator.estimator.model_file import FORMAT, META_MEMBER
from grinding_force_estimator.training.network import build_estimator
from grinding_force_estimator.estimator.runtime import make_fused
from grinding_force_estimator.estimator.model_file import save_model


class Payload:
    """Unpickling this calls ``open(marker, 'w')``: creates the marker file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, 'w'))


def members(path):
    """``{name: bytes}`` of a zip."""
    with zipfile.ZipFile(path) as z:
        return {n: z.read(n) for n in z.namelist()}


def write_members(path, items):
    with zipfile.ZipFile(path, 'w', zipfile.ZIP_STORED) as z:
        for name, data in items.items():
            z.writestr(name, data)
    return path


def npy(array, allow_pickle=False):
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=allow_pickle)
    return buf.getvalue()


def rewrite(good, out, meta=None, weights=None):
    """A copy of the format-2 file ``good`` with ``meta(dict)`` / ``weights(dict of bytes)``
    applied in place."""
    items = members(good)
    m = json.loads(items[META_MEMBER])
    if meta is not None:
        meta(m)
    items[META_MEMBER] = json.dumps(m).encode()
    if weights is not None:
        weights(items)
    return write_members(out, items)


def torch_v1(est, path, mutate=None):
    """``est`` in the format-1 (torch) layout of earlier releases."""
    import torch
    from grinding_force_estimator.estimator.model_file import meta_of
    meta = meta_of(est)
    meta['format_version'] = 1
    payload = {'format': FORMAT, 'format_version': 1,
               'meta': json.dumps(meta, sort_keys=True),
               'state': {k: torch.from_numpy(np.asarray(v)) for k, v in est.weights.items()}}
    if mutate is not None:
        mutate(payload)
    torch.save(payload, path)
    return path


def make_bad_files(d):
    """``(good path, {case: (path, marker or None, expected message fragment)})`` in ``d``."""
    good = save_model(d / 'good.npz', build_estimator('cnn_ms', seed=0))
    data = good.read_bytes()
    cases = {'missing': (d / 'missing.npz', None, "missing.npz' does not exist")}
    (d / 'truncated.npz').write_bytes(data[:len(data) // 2])
    cases['truncated'] = (d / 'truncated.npz', None, 'cannot load model file')
    (d / 'empty.npz').write_bytes(b'')
    cases['empty'] = (d / 'empty.npz', None, 'cannot load model file')
    (d / 'garbage.npz').write_bytes(np.random.default_rng(0).bytes(4096))
    cases['corrupt'] = (d / 'garbage.npz', None, 'cannot load model file')
    inner = bytearray(data)              # a weights record overwritten; the zip still opens
    i = data.find(b'1.weight.npy')
    inner[i + 300:i + 500] = b'\xff' * 200
    (d / 'inner.npz').write_bytes(bytes(inner))
    cases['corrupt_inside_zip'] = (d / 'inner.npz', None, 'corrupt (CRC mismatch)')
    rewrite(good, d / 'future.npz', meta=lambda m: m.__setitem__('format_version', 99))
    cases['future_version'] = (d / 'future.npz', None, 'format_version 99')
    rewrite(good, d / 'kind.npz', meta=lambda m: m.__setitem__('kind', 'svm'))
    cases['unknown_kind'] = (d / 'kind.npz', None, "unknown model kind 'svm'")
    rewrite(good, d / 'bands.npz',
            meta=lambda m: m['feature_config'].__setitem__('drop_low', 2))   # 48 bands, not 45
    cases['config_does_not_fit'] = (d / 'bands.npz', None, 'does not fit')
    rewrite(good, d / 'shape.npz',
            weights=lambda w: w.__setitem__('1.weight.npy', npy(np.zeros((3, 3), np.float32))))
    cases['weights_do_not_fit'] = (d / 'shape.npz', None, "weights '1.weight' have shape")
    nan = np.zeros((20, 45, 3), np.float32)
    nan[0, 0, 0] = np.nan
    rewrite(good, d / 'nan.npz', weights=lambda w: w.__setitem__('1.weight.npy', npy(nan)))
    cases['non_finite_weights'] = (d / 'nan.npz', None, 'contain NaN or Inf')
    write_members(d / 'other.npz', {'x.npy': npy(np.zeros(3))})
    cases['not_a_model'] = (d / 'other.npz', None, 'not a grinding_force_estimator model')
    marker = d / 'object_array.marker'
    rewrite(good, d / 'object_array.npz', weights=lambda w: w.__setitem__(
        '1.weight.npy', npy(np.array([Payload(marker)], dtype=object), allow_pickle=True)))
    cases['pickle_npy'] = (d / 'object_array.npz', marker, 'is not a plain array')
    # format 1 (torch) files with pickle payloads: torch zip, legacy torch, a bare pickle
    import torch
    for name, save in (
            ('pickle_zip', lambda obj, p: torch.save(obj, p)),
            ('pickle_legacy', lambda obj, p: torch.save(obj, p,
                                                        _use_new_zipfile_serialization=False)),
            ('pickle_bare', lambda obj, p: p.write_bytes(pickle.dumps(obj)))):
        marker = d / f'{name}.marker'
        path = d / f'{name}.pt'
        save({'format': FORMAT, 'format_version': 1, 'meta': '{}',
              'state': {'x': Payload(marker)}}, path)
        cases[name] = (path, marker, 'cannot load model file')
    return good, cases


def check_markers_work(d):
    """The markers really work: unpickling without protection creates them."""
    import torch
    probe = d / 'probe.marker'
    torch.save({'x': Payload(probe)}, d / 'probe.pt')
    torch.load(d / 'probe.pt', weights_only=False)
    ok = probe.exists()
    os.remove(probe)
    return ok


def any_estimator(kind, seed=2, rng=None):
    """An untrained estimator of ``kind`` whose normalisation is not the identity (so that
    folding it into the weights is exercised); fused: around such a cnn_ms."""
    if kind == 'lpf':
        return build_estimator('lpf')
    rng = rng or np.random.default_rng(seed)
    base = 'cnn_ms' if kind == 'fused' else kind
    est = build_estimator(base, seed=seed)
    width = est.feature_config.shape[-1] if len(est.feature_config.shape) > 1 else 1
    est = build_estimator(base, seed=seed, normalisation=Normalisation(
        list(rng.normal(0, 1, width)), list(rng.uniform(0.5, 2.0, width)), 2.5, 1.7))
    return make_fused(est) if kind == 'fused' else est


def full_disk(monkeypatch):
    """Every weights member written from now on fails with ENOSPC (a disk full mid-write)."""
    real = zipfile.ZipFile.writestr

    def writestr(self, name, data, *a, **k):
        if name.endswith('.npy'):
            raise OSError(28, 'No space left on device')
        return real(self, name, data, *a, **k)
    monkeypatch.setattr(zipfile.ZipFile, 'writestr', writestr)
