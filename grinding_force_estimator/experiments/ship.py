"""Shipping the models of a full run (``gfe reproduce --ship DIR``): the CNN+MS(LC) network
trained on the calibration data with ``training.LAW`` and in-air windows
(:data:`~.law.LAW_MODEL`) as ``DIR/cnn_ms.npz`` and the fused estimator around it as
``DIR/fused.npz`` (the force_estimator node's default), each with its test metrics on cases
a) to d) (``cnn_ms.report.json``, ``fused.report.json``). Both files are format 2 (numpy
reads them)."""

import hashlib
from pathlib import Path

from grinding_force_estimator.training.dataset import manifest_hash, read_manifest
from grinding_force_estimator.experiments.paper import CASES
from grinding_force_estimator.io import atomic
from grinding_force_estimator.estimator.model_file import SHIPPED_DEFAULT, SHIPPED_MS, load_model
from grinding_force_estimator.estimator.model_file import save_model


def _report(target, est, results, dirs, settings, name):
    training = est.meta.get('training') or {}
    return {
        'model': target.name, 'sha256': hashlib.sha256(target.read_bytes()).hexdigest(),
        'kind': est.kind, 'feature_config': est.feature_config.to_dict(),
        'parameters': training.get('parameters'),
        'training': {k: v for k, v in training.items() if k != 'curve'},
        'eval_stride': settings['eval_stride'],
        'reproduction_model': name,
        'test': {case: {'dataset': CASES[case], 'manifest_sha256': manifest_hash(dirs[n]),
                        'settings': read_manifest(dirs[n]).get('settings'),
                        'overall': results[case][name]['overall'],
                        'trials': results[case][name]['trials']}
                 for case, n in CASES.items()},
    }


def ship_model(paths, results, dirs, settings, ship_dir, ms_name, fused_name='fused'):
    """Write the reproduction's models ``paths[ms_name]`` and ``paths[fused_name]`` to
    ``ship_dir`` as :data:`SHIPPED_MS` and :data:`SHIPPED_DEFAULT` with their reports;
    returns ``{file name: sha256}``."""
    ship_dir = Path(ship_dir)
    ship_dir.mkdir(parents=True, exist_ok=True)
    out = {}
    for name, file_name in ((ms_name, SHIPPED_MS), (fused_name, SHIPPED_DEFAULT)):
        est = load_model(paths[name])
        target = save_model(ship_dir / file_name, est)
        rep = _report(target, est, results, dirs, settings, name)
        atomic.write_json(target.with_suffix('.report.json'), rep)
        out[file_name] = rep['sha256']
    return out
