"""Shipping the model: the CNN+MS(LC) model of a full run copied to ``models/cnn_ms.pt`` with
its test metrics ``models/cnn_ms.report.json`` (``gfe reproduce --ship DIR``)."""

import hashlib
import os
import shutil
from pathlib import Path

from grinding_force_estimator import evaluation as E
from grinding_force_estimator import training as T
from grinding_force_estimator.experiments.paper import CASES


def ship_model(model_path, results, dirs, settings, ship_dir, name='cnn_ms'):
    """Copy the CNN+MS(LC) model ``name`` of ``results`` (the full run: :data:`AIR_MODEL`) to
    ``ship_dir/cnn_ms.pt`` with its test metrics ``cnn_ms.report.json``."""
    from grinding_force_estimator.models import load_model
    ship_dir = Path(ship_dir)
    ship_dir.mkdir(parents=True, exist_ok=True)
    est = load_model(model_path)
    target = ship_dir / 'cnn_ms.pt'
    tmp = ship_dir / f'.cnn_ms.pt.tmp-{os.getpid()}'
    shutil.copyfile(model_path, tmp)
    os.replace(tmp, target)
    digest = hashlib.sha256(target.read_bytes()).hexdigest()
    rep = {
        'model': 'cnn_ms.pt', 'sha256': digest, 'kind': est.kind,
        'feature_config': est.feature_config.to_dict(),
        'parameters': est.meta['training'].get('parameters'),
        'training': {k: v for k, v in est.meta['training'].items() if k != 'curve'},
        'eval_stride': settings['eval_stride'],
        'reproduction_model': name,
        'test': {case: {'dataset': CASES[case], 'manifest_sha256': T.manifest_hash(dirs[n]),
                        'settings': T.read_manifest(dirs[n]).get('settings'),
                        'overall': results[case][name]['overall'],
                        'trials': results[case][name]['trials']}
                 for case, n in CASES.items()},
    }
    E.write_json(ship_dir / 'cnn_ms.report.json', rep)
    return {'path': str(target), 'sha256': digest}
