"""The hysteresis test: the wrist sensor's residual after each release of nine alternating
100 N pushes, beside the paper's."""

from pathlib import Path

import numpy as np

from grinding_force_estimator.training.dataset import read_manifest
from grinding_force_estimator.experiments.common import rounded
from grinding_force_estimator.experiments.paper import PAPER


def hysteresis_summary(data_dir, model_paths=None):
    """Residual after each release of the hysteresis trials (the simulator's per-push
    ``hysteresis_residuals_n``: sign x mean of wrist - true force.z over the last 0.3 s of each
    rest), their mean and variance (ddof=1), beside the paper's; ``None`` without a dataset."""
    if data_dir is None:
        return None
    manifest = read_manifest(data_dir)
    per_trial = {}
    for entry in manifest['trials']:
        meta = dict(entry.get('metadata') or {})
        res = meta.get('hysteresis_residuals_n')
        if res:
            per_trial[entry.get('name') or Path(entry['path']).name] = [float(r) for r in res]
    flat = np.asarray([r for v in per_trial.values() for r in v], dtype=float)
    return {'trials': len(per_trial), 'pushes_per_trial': max((len(v) for v in
                                                               per_trial.values()), default=0),
            'push_peak_n': (manifest['trials'][0].get('metadata') or {}).get('push_peak_n'),
            'residuals_n': {k: [rounded(r) for r in v] for k, v in per_trial.items()},
            'residual_mean_n': rounded(float(flat.mean())) if flat.size else None,
            'residual_variance_n2': rounded(float(flat.var(ddof=1))) if flat.size > 1
            else None,
            'paper': PAPER['hysteresis']}
