"""The model the demo's force_estimator loads: the shipped fused model (the node's default), or
a given CNN+MS network wrapped in the fused estimator with the contact gate above the network's
in-air level (pure; no rclpy).

:func:`air_estimate` simulates the tool in the air in this process (the one episode loop,
:class:`grinding_force_estimator.sim.episode.Episode`).
"""

import dataclasses
import math
import tempfile
from pathlib import Path

import numpy as np

from grinding_force_estimator.demo import letter
from grinding_force_estimator.demo.config import DemoConfig
from grinding_force_estimator.errors import ModelFileError
from grinding_force_estimator.estimator.model_file import save_model


def prepare_model(config, model_path=None, work_dir=None):
    """The model file the force_estimator node loads, and a description.

    ``model_path`` default: the shipped fused model ``models/fused.npz`` (the node's own
    default, loaded as it is) for ``estimator='fused'``, the shipped ``models/cnn_ms.npz`` for
    ``'ms'``. A CNN+MS file with ``estimator='fused'`` is wrapped in the fused estimator with
    the contact gate of :func:`training.facts.contact_gate_n` above its in-air
    level (:func:`air_level`), written to ``work_dir``. A missing model raises ModelFileError
    naming the path and the fix.
    """
    from grinding_force_estimator.training.facts import contact_gate_n
    from grinding_force_estimator.estimator.model_file import (SHIPPED_DEFAULT, SHIPPED_MS,
                                                               load_model, shipped_model_path)
    from grinding_force_estimator.estimator.runtime import make_fused
    shipped = SHIPPED_MS if config.estimator == 'ms' else SHIPPED_DEFAULT
    path = Path(model_path) if model_path else Path(shipped_model_path(shipped))
    if not path.is_file():
        raise ModelFileError(
            f'model file {str(path)!r} does not exist. The demo needs a trained model: the '
            f'shipped models/{shipped}, or train one (gfe simulate --dataset continuous --out '
            'DIR; gfe train --data DIR --model fused --recipe law --out FILE) and pass --model '
            'FILE')
    est = load_model(path)
    if est.kind not in ('cnn_ms', 'fused'):
        raise ModelFileError(f'model {str(path)!r} is a {est.kind!r} model; the demo needs '
                             'cnn_ms (or fused)')
    if config.estimator == 'ms':
        if est.kind == 'fused':
            raise ModelFileError(f'estimator=ms needs a cnn_ms model, {str(path)!r} is fused')
        return path, est, {'model_path': str(path), 'estimator': 'ms', 'kind': est.kind}
    if est.kind == 'fused':
        return path, est, {'model_path': str(path), 'estimator': 'fused', 'kind': 'fused',
                           'fusion': est.fusion.to_dict()}
    # No operator ~/tare: the offset is one the wrist's own tare does not remove, and nobody
    # tares the conventional loop either (docs/demo.md)
    air = air_level(est, config)
    base = make_fused(est).fusion
    est = make_fused(est, dataclasses.replace(base, contact_threshold_n=contact_gate_n(
        air['level_n'])))
    work_dir = Path(work_dir or tempfile.mkdtemp(prefix='gfe_demo_'))
    out = save_model(work_dir / 'fused_demo.npz', est)
    return Path(out), est, {'model_path': str(path), 'estimator': 'fused', 'kind': 'fused',
                            'fusion': est.fusion.to_dict(), 'air_estimate': air}


def air_level(est, config=None):
    """The MS network's in-air level for the contact gate [N]: ``{'level_n', 'source', ...}``.

    ``meta['training']['air_level_n']`` of the model when the trainer recorded it, else the
    largest MS estimate of :func:`air_estimate` (in-process simulation: the scenario's own
    moves, lifted clear of the workpiece).
    """
    meta = (getattr(est, 'meta', None) or {}).get('training') or {}
    v = meta.get('air_level_n') if isinstance(meta, dict) else None
    if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
        return {'level_n': float(v), 'source': "model meta['training']['air_level_n']"}
    air = air_estimate(est, config or DemoConfig())
    return dict(air, level_n=air['max_n'],
                source='in-process simulation of the path 6 mm above the workpiece, maximum')


def air_estimate(est, config, clear_m=0.006, seed=12345):
    """The MS network's estimate with the tool in the air (spindle running, wrist sensor with
    its errors, tared at 1 s) while it makes the scenario's moves ``clear_m`` above the
    workpiece (lifts and descents included: the MS network reacts to them):
    ``{'mean_n', 'p99_n', 'max_n'}`` [N] over the path.

    Measured along the path, not with the tool held still: a network trained on contact
    windows only read 1.2 N mean / 1.8 N p99 in the air held still, moving up to 4 N
    (docs/demo.md); the shipped one, trained with in-air windows, 0.02 N mean, 0.48 N max.
    """
    from grinding_force_estimator.sim.episode import Episode
    from grinding_force_estimator.sim.physics import GrinderParams, GrindingSim
    from grinding_force_estimator.sim.sensor import FTSensorModel, SensorParams
    ep = Episode(GrindingSim(GrinderParams(), seed=seed,
                             sensor=FTSensorModel(SensorParams(randomise=False), seed=seed)),
                 tare_step=1000, in_air=True, what='air_estimate')
    path = config.path()
    up = np.array([0.0, 0.0, clear_m])
    n_lift = 1200
    cmds = letter.sample_path(path.points[0] + up, path.points[1:] + up, config.feed_m_per_s)
    n = n_lift + cmds.shape[0]
    w = np.empty(n)
    for k in range(n):
        w[k] = ep.step(path.points[0] + up if k < n_lift else cmds[k - n_lift]).wrist[2]
    sig = w[1000:]
    ms = np.asarray(est.ms_signal(sig) if est.kind == 'fused' else est.estimate_signal(sig))
    ms = ms[-(n - n_lift):]                 # the path (after the warm-up of the window)
    ms = ms[np.isfinite(ms)]
    return {'mean_n': float(ms.mean()), 'p99_n': float(np.percentile(ms, 99)),
            'max_n': float(ms.max())}


def load(path):
    """The model file ``path`` loaded (:func:`estimator.model_file.load_model`)."""
    from grinding_force_estimator.estimator.model_file import load_model
    return load_model(path)
