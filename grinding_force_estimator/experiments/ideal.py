"""The ideal-physics check (``gfe reproduce --ideal-check``): physics or pipeline? The same
pipeline on Data1/Data3 simulated without per-trial randomisation (not in the paper)."""

import time
from pathlib import Path

from grinding_force_estimator.training.dataset import load_trials
from grinding_force_estimator.evaluation import evaluate as E
from grinding_force_estimator.training import trainer as T
from grinding_force_estimator.experiments.common import rounded
from grinding_force_estimator.progress import to_stderr
from grinding_force_estimator.io import atomic


def ideal_physics_check(out_dir, epochs=300, jobs=2, progress=to_stderr):
    """Physics or pipeline? The same pipeline on Data1/Data3 simulated with every per-trial
    randomisation off (``randomise=False``: friction coefficient, motor, supply, unbalance and
    sensor draws fixed), 6 + 2 trials per z command, for LPF, CNN, CNN+MS(LC) and CNN+MS(all).
    Writes ``out_dir/ideal_check.json`` and returns its content. Not part of the paper."""
    from grinding_force_estimator.sim import datasets as D
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    kw = {'train_per_command': 6, 'test_per_command': 2, 'randomise': False}
    dirs = {n: Path(D.simulate_dataset(n, out_dir / 'cache' / f'ideal_{n}', jobs=jobs,
                                       progress=None, **kw)) for n in ('data1', 'data3')}
    tests = {n: load_trials(d, 'test') for n, d in dirs.items()}
    rmse = {}
    for kind in ('lpf', 'cnn', 'cnn_ms', 'cnn_ms_all'):
        est, meta = T.train_on_dataset(dirs['data1'], kind, epochs=epochs,
                                       progress=lambda m: None)
        rmse[kind] = {'train_rmse': rounded(meta['train_rmse']),
                      'val_rmse': rounded(meta['val_rmse'])}
        for case, n in (('a', 'data1'), ('c', 'data3')):
            r = E.evaluate_trials({kind: est}, tests[n], stride=4)
            rmse[kind][case] = rounded(r[kind]['overall']['rmse'])
        progress(f'[ideal check] {kind}: {rmse[kind]}')
    result = {'settings': kw, 'epochs': epochs, 'eval_stride': 4, 'rmse': rmse,
              'run_time_s': round(time.perf_counter() - t0, 1)}
    atomic.write_json(out_dir / 'ideal_check.json', result)
    return result
