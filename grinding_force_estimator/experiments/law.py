"""The shipped models: CNN+MS trained as recommended (issue 13, docs/calibration.md) on the
``continuous`` calibration dataset (one random level per trial over 0.4-7.5 N, 80 trials,
:data:`sim.datasets.CALIBRATION_SETTINGS`) with :data:`training.LAW` (the spectral shift, 300
epochs) and the in-air recordings, and the fused estimator around it.

The paper's models stay trained on Data1 (five levels) for the paper's tables; these two are
scored on the same cases a) to d) and, per force level, on the calibration dataset's own test
trials (fresh trials at 13 levels from 0.5 to 6.5 N, most of them between any two training
levels drawn), beside the paper-trained in-air model :data:`air.AIR_MODEL` that the earlier
releases shipped.
"""

from pathlib import Path

from grinding_force_estimator.evaluation import evaluate as E
from grinding_force_estimator.training import trainer as T
from grinding_force_estimator.training.dataset import load_trials
from grinding_force_estimator.experiments.air import AIR_MODEL
from grinding_force_estimator.experiments.paper import CASES
from grinding_force_estimator.training.facts import fuse
from grinding_force_estimator.progress import every

LAW_MODEL, LAW_FUSED = 'cnn_ms_law', 'fused_law'
#: The models this experiment compares, per case and per level.
COMPARED = (AIR_MODEL, 'fused', LAW_MODEL, LAW_FUSED)
TITLES = {AIR_MODEL: 'CNN+MS, Data1 (5 levels)', 'fused': 'fused, Data1',
          LAW_MODEL: 'CNN+MS, calibration data + shift', LAW_FUSED: 'fused, calibration data'}
#: ``sim.datasets.simulate_dataset('continuous', ...)`` settings of the quick run (the full
#: run uses ``CALIBRATION_SETTINGS``).
SIM_QUICK = {'train_trials': 8, 'force_bands_n': ((0.4, 7.5),), 'levels_per_contact': 1,
             'hold_s': 3.0, 'test_per_level': 1, 'test_duration_s': 4.0,
             'test_levels_n': (1.0, 3.0, 5.0)}


def simulate(cache_dir, quick, jobs, progress):
    """Simulate (or reuse) the calibration dataset under ``cache_dir/calibration``."""
    from grinding_force_estimator.sim import datasets as D
    settings = SIM_QUICK if quick else D.CALIBRATION_SETTINGS

    def sim_progress(done, total, entry, elapsed):
        if done == total or done % max(1, total // 5) == 0:
            progress(f'[simulate calibration] {done}/{total} trials ({elapsed:.0f} s)')

    return Path(D.simulate_dataset('continuous', Path(cache_dir) / 'calibration', jobs=jobs,
                                   progress=sim_progress, **settings))


def train(data_dir, air_dir, settings, models_dir, progress):
    """Train :data:`LAW_MODEL` (``training.LAW``; the quick run: ``settings['epochs']`` if
    fewer) with the in-air windows and wrap it in :data:`LAW_FUSED`. Returns ``(paths {name:
    Path}, training {name: summary})``."""
    from grinding_force_estimator.estimator.model_file import load_model
    trials = load_trials(data_dir, split='train')
    config = T.LAW.replace(epochs=min(T.LAW.epochs, settings['epochs']), seed=settings['seed'],
                           batch_size=settings['batch_size'], stride=settings['train_stride'],
                           threads=1)
    paths = {LAW_MODEL: Path(models_dir) / f'{LAW_MODEL}.npz',
             LAW_FUSED: Path(models_dir) / f'{LAW_FUSED}.npz'}
    meta = _reusable(paths[LAW_MODEL], data_dir, air_dir, config)
    if meta is not None:
        progress(f'[reproduce] reusing {paths[LAW_MODEL]} (same data, settings and seed)')
    else:
        progress(f'[reproduce] training {LAW_MODEL} on {Path(data_dir).name} ({len(trials)} '
                 f'trials, {config.epochs} epochs, shift_bands {config.shift_bands:g})')
        est, meta = T.train_on_dataset(data_dir, 'cnn_ms', config=config, trials=trials,
                                       air_data=air_dir, name=LAW_MODEL,
                                       progress=every(progress, 10))
        T.save_trained(est, meta, paths[LAW_MODEL])
    fused, fmeta = fuse(load_model(paths[LAW_MODEL]), data_dir, trials,
                        settings['train_stride'], progress=progress)
    T.save_trained(fused, fmeta, paths[LAW_FUSED])
    keys = ('train_rmse', 'val_rmse', 'train_windows', 'val_windows', 'epochs',
            'shift_bands', 'train_wall_time_s', 'dataset')
    return paths, {LAW_MODEL: {k: meta.get(k) for k in keys},
                   LAW_FUSED: dict({k: fmeta.get(k) for k in keys},
                                  fusion=fused.fusion.to_dict())}


def _reusable(path, data_dir, air_dir, config):
    """The training metadata of ``path`` if it was trained on these data with ``config``."""
    from grinding_force_estimator.training.dataset import manifest_hash
    from grinding_force_estimator.errors import ModelFileError
    from grinding_force_estimator.estimator.model_file import load_model
    if not Path(path).is_file():
        return None
    try:
        meta = load_model(path).meta.get('training') or {}
    except ModelFileError:
        return None
    same = (meta.get('manifest_sha256') == manifest_hash(data_dir)
            and meta.get('air_data_sha256') == manifest_hash(air_dir)
            and all(meta.get(k) == v for k, v in T.recorded_config(config.replace(
                air_windows=config.air_windows or air_dir is not None)).items()))
    return meta if same else None


def per_level(data_dir, paths, stride):
    """Per-level RMSE and mean bias [N] of :data:`COMPARED` on the calibration dataset's test
    trials (:func:`evaluation.per_level`; JSON keys are the levels as strings)."""
    from grinding_force_estimator.estimator.model_file import load_model
    trials = load_trials(data_dir, split='test')
    ests = {m: load_model(paths[m]) for m in COMPARED}
    result = E.evaluate_trials(ests, trials, stride=stride)
    levels = E.per_level(result, trials)
    return {'overall': {m: result[m]['overall'] for m in COMPARED},
            'levels': {m: {f'{lv:g}': row for lv, row in rows.items() if lv is not None}
                       for m, rows in levels.items()}}


def law_table(results, levels):
    """The report's ``law_model`` entry: RMSE per case of :data:`COMPARED` (from the
    reproduction's ``results``) and the per-level rows of :func:`per_level`."""
    return {'cases': {case: {m: results[case][m]['overall']['rmse'] for m in COMPARED}
                      for case in CASES}, 'calibration_test': levels}


def tables_lines(entry):
    """Markdown lines of the ``law_model`` report entry."""
    lines = ['', '## The shipped models: trained on the calibration data (random levels, '
             'spectral shift) vs on Data1, RMSE [N]', '',
             '| case | ' + ' | '.join(TITLES[m] for m in COMPARED) + ' |',
             '|---|' + '---|' * len(COMPARED)]
    for case, row in entry['cases'].items():
        lines.append(f'| {case}) | ' + ' | '.join(f'{row[m]:.3f}' for m in COMPARED) + ' |')
    cal = entry['calibration_test']
    lines += ['', 'Per force level on fresh calibration-protocol trials (z 0, force command '
              'at the level; RMSE / mean bias [N]):', '',
              '| level [N] | ' + ' | '.join(TITLES[m] for m in COMPARED) + ' |',
              '|---|' + '---|' * len(COMPARED)]
    keys = sorted(cal['levels'][COMPARED[0]], key=float)
    for lv in keys:
        cells = []
        for m in COMPARED:
            row = cal['levels'][m].get(lv)
            cells.append('-' if row is None else f'{row["rmse"]:.3f} / {row["bias"]:+.3f}')
        lines.append(f'| {lv} | ' + ' | '.join(cells) + ' |')
    lines.append('| all | ' + ' | '.join(f'{cal["overall"][m]["rmse"]:.3f}' for m in COMPARED)
                 + ' |')
    return lines
