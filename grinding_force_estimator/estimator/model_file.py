"""The model file: weights numpy reads, and a JSON meta that carries every setting.

Format 2 (written by :func:`save_model`, read with numpy alone): an uncompressed zip, i.e. a
``.npz`` that ``numpy.load`` opens without pickle, holding

* ``meta.json``: ``{"format": "grinding_force_estimator.model", "format_version": 2, "kind",
  "name", "feature_config", "arch", "normalisation", "fusion" (fused), "lpf_cutoff_hz"
  (lpf), "training": {...}}``: the full feature config, so training and serving cannot
  disagree, and the training facts the fused gate and the self-diagnosis use;
* ``<parameter>.npy`` per network parameter (torch names, e.g. ``1.weight``; float32).

Format 1 (earlier releases): ``torch.save`` of a dict of tensors and the same meta. It is
read with ``torch.load(weights_only=True)`` (no pickle payload can run) when torch is
installed, and converted once with ``gfe model convert OLD NEW``; the runtime (node, replay)
never imports torch for a format-2 file.

Every refusal raises :class:`~grinding_force_estimator.errors.ModelFileError` naming the file
and the reason: missing, truncated or corrupt (zip CRC), not a model file, a future format,
an unknown kind, a feature config or weights that do not fit, non-finite weights.
"""

import dataclasses
import io
import json
import zipfile
from pathlib import Path

import numpy as np

from grinding_force_estimator.errors import ConfigError, ModelFileError
from grinding_force_estimator.estimator.features import FeatureConfig
from grinding_force_estimator.estimator.forward import Normalisation, arch_input, default_arch
from grinding_force_estimator.estimator.filters import FT_LOWPASS_HZ
from grinding_force_estimator.estimator.fusion_config import FusionConfig
from grinding_force_estimator.io import atomic
from grinding_force_estimator.estimator.runtime import Estimator, check_kind, feature_config_for

FORMAT = 'grinding_force_estimator.model'
FORMAT_VERSION = 2
META_MEMBER = 'meta.json'
#: The model ``ros2 run ... force_estimator`` loads without a ``model_path``: the fused
#: estimator (drift-free with the low-pass's accuracy and lag; docs/reproduction.md).
SHIPPED_DEFAULT = 'fused.npz'
#: Its CNN+MS network alone (the paper's model, for ``gfe demo --estimator ms`` and retraining).
SHIPPED_MS = 'cnn_ms.npz'


def meta_of(estimator, training=None):
    """The JSON meta of ``estimator`` (what the file stores besides the weights)."""
    meta = {'format': FORMAT, 'format_version': FORMAT_VERSION, 'kind': estimator.kind,
            'name': estimator.name, 'feature_config': estimator.feature_config.to_dict(),
            'training': dict(training if training is not None
                             else estimator.meta.get('training') or {})}
    if estimator.kind == 'fused':
        meta['fusion'] = estimator.fusion.to_dict()
    if estimator.kind == 'lpf':
        meta['lpf_cutoff_hz'] = estimator.lpf_cutoff_hz
    else:
        meta['arch'] = estimator.arch
        meta['normalisation'] = dataclasses.asdict(estimator.normalisation)
    for key, value in estimator.meta.items():
        meta.setdefault(key, value)
    return meta


def save_model(path, estimator, training=None):
    """Write ``estimator`` as a format-2 model file at ``path`` (atomic); returns the Path."""
    path = Path(path)
    text = json.dumps(atomic.jsonable(meta_of(estimator, training)), sort_keys=True,
                      allow_nan=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic.replacing(path) as tmp:
        with zipfile.ZipFile(tmp, 'w', zipfile.ZIP_STORED) as archive:
            archive.writestr(META_MEMBER, text)
            for name, value in sorted((estimator.weights or {}).items()):
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.ascontiguousarray(value, np.float32),
                                          allow_pickle=False)
                archive.writestr(f'{name}.npy', buf.getvalue())
    return path


def _fail(path, why):
    raise ModelFileError(f'cannot load model file {str(path)!r} safely: {why}')


def _first_line(exc, limit=200):
    return (str(exc).splitlines() or [''])[0][:limit]


def _read_archive(path):
    """``(meta dict, {name: array}, format_version)`` of a model file of either format."""
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()            # CRC of every member: catches bit rot
            if bad is not None:
                _fail(path, f'member {bad!r} is corrupt (CRC mismatch)')
            names = archive.namelist()
            if META_MEMBER not in names:
                if any(n.endswith('data.pkl') for n in names):
                    return _read_torch(path)
                raise ModelFileError(f'{str(path)!r} is not a grinding_force_estimator model '
                                     'file (no meta.json)')
            try:
                meta = json.loads(archive.read(META_MEMBER).decode())
            except (UnicodeDecodeError, ValueError) as exc:
                _fail(path, f'meta.json is not JSON ({_first_line(exc)})')
            weights = {}
            for name in names:
                if name == META_MEMBER:
                    continue
                if not name.endswith('.npy'):
                    _fail(path, f'unexpected member {name!r}')
                with archive.open(name) as f:
                    try:
                        weights[name[:-4]] = np.lib.format.read_array(f, allow_pickle=False)
                    except ValueError as exc:   # a pickled object array is refused here
                        _fail(path, f'member {name!r} is not a plain array '
                                    f'({_first_line(exc)})')
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        _fail(path, f'not a complete model archive ({type(exc).__name__}: '
                    f'{_first_line(exc)})')
    return meta, weights, None


def _read_torch(path):
    """A format-1 (``torch.save``) file, with ``weights_only=True``; needs torch."""
    try:
        import torch
    except ImportError:
        raise ModelFileError(
            f'{str(path)!r} is a format-1 (torch) model file and torch is not installed '
            'here; convert it once where torch is: gfe model convert OLD NEW') from None
    try:
        payload = torch.load(path, map_location='cpu', weights_only=True)
    except Exception as exc:  # torch raises many types for bad files
        _fail(path, f'{type(exc).__name__}: {_first_line(exc)}')
    if not isinstance(payload, dict) or payload.get('format') != FORMAT:
        raise ModelFileError(f'{str(path)!r} is not a grinding_force_estimator model file')
    version = payload.get('format_version')
    if version != 1:
        raise ModelFileError(f'{str(path)!r} has format_version {version!r} in a torch '
                             'archive; only format 1 was written with torch')
    try:
        meta = json.loads(payload['meta'])
        state = payload['state']
        weights = {k: v.detach().cpu().numpy() for k, v in state.items()}
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ModelFileError(f'{str(path)!r} does not fit: {type(exc).__name__}: '
                             f'{_first_line(exc)}') from None
    meta['format'], meta['format_version'] = FORMAT, 1
    return meta, weights, 1


def load_model(path):
    """Load a model file into an :class:`~grinding_force_estimator.estimator.runtime.Estimator`,
    refusing anything that does not fit (see the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f'model file {str(path)!r} does not exist')
    meta, weights, _ = _read_archive(path)
    if not isinstance(meta, dict) or meta.get('format') != FORMAT:
        raise ModelFileError(f'{str(path)!r} is not a grinding_force_estimator model file')
    version = meta.get('format_version')
    if isinstance(version, bool) or not isinstance(version, int) or \
            not 1 <= version <= FORMAT_VERSION:
        raise ModelFileError(f'{str(path)!r} has format_version {version!r}; this package '
                             f'reads versions 1..{FORMAT_VERSION}')
    try:
        kind = meta['kind']
        try:
            check_kind(kind)
        except ConfigError:
            raise ModelFileError(f'{str(path)!r} has unknown model kind {kind!r}') from None
        feature_config = FeatureConfig.from_dict(meta['feature_config'])
        expected = feature_config_for(kind).representation
        if feature_config.representation != expected:
            raise ModelFileError(f'{str(path)!r}: kind {kind!r} needs representation '
                                 f'{expected!r}, file has {feature_config.representation!r}')
        if kind == 'lpf':
            return Estimator(kind, feature_config, meta=meta,
                             lpf_cutoff_hz=meta.get('lpf_cutoff_hz', FT_LOWPASS_HZ))
        arch = meta['arch']
        if arch_input(arch) != arch_input(default_arch(kind, feature_config.shape)):
            raise ModelFileError(f'{str(path)!r}: architecture input {arch_input(arch)} does '
                                 f'not fit the feature shape {feature_config.shape}')
        normalisation = Normalisation(**meta['normalisation'])
        fusion = FusionConfig.from_dict(meta['fusion']) if kind == 'fused' else None
        return Estimator(kind, feature_config, weights, normalisation, meta=meta, arch=arch,
                         fusion=fusion)
    except ModelFileError as exc:
        if str(path) in str(exc):
            raise
        raise ModelFileError(f'{str(path)!r}: {exc}') from None
    except (ConfigError, KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(f'{str(path)!r} does not fit: {type(exc).__name__}: '
                             f'{_first_line(exc, 300)}') from None


def file_format_version(path):
    """The format version of a model file (1: torch, 2: numpy) without building it."""
    return _read_archive(Path(path))[0].get('format_version')


def convert_model(src, dst):
    """Rewrite any readable model file as format 2 at ``dst``; returns ``dst``."""
    est = load_model(src)
    return save_model(dst, est)


def _share_dir():
    try:
        from ament_index_python.packages import get_package_share_directory
        share = Path(get_package_share_directory('grinding_force_estimator')) / 'models'
        if share.is_dir():
            return share
    except Exception:  # ament index absent or package not installed through colcon
        pass
    return Path(__file__).resolve().parents[2] / 'models'


def shipped_model_path(name=SHIPPED_DEFAULT):
    """Path of a shipped model (the package's share dir when installed, else the source
    tree): by default the fused estimator."""
    return _share_dir() / name
