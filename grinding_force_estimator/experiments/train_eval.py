"""Training every model of the reproduction on Data1 and evaluating every model on the test
trials of every case, in ``jobs`` worker processes of one torch thread each (``jobs=1``: in
this process). A model file trained exactly as asked is reused."""

import concurrent.futures
import multiprocessing
import sys
from pathlib import Path

from grinding_force_estimator.training.dataset import (entry_fields, load_trials, manifest_hash,
                                              read_manifest, split_validation, with_labels)
from grinding_force_estimator.training.facts import fuse
from grinding_force_estimator.training.windows import cached_window_set
from grinding_force_estimator.evaluation import evaluate as E
from grinding_force_estimator.training import trainer as T
from grinding_force_estimator.experiments.air import AIR_MODEL
from grinding_force_estimator.experiments.cases import REPORT_MODELS
from grinding_force_estimator.experiments.common import fmt_n
from grinding_force_estimator.experiments.frequency import METHODS
from grinding_force_estimator.experiments.low_band import ABLATION_CASES, ABLATION_K, \
    ablation_model
from grinding_force_estimator.experiments.paper import CASES
from grinding_force_estimator.experiments.tared import TARED_MODEL
from grinding_force_estimator.experiments.zero_pad import ZERO_PAD_MODEL


def model_specs(settings):
    """Every model to train: ``{name: {'kind', 'drop_low', 'pad_mode'}}``, longest first."""
    specs = {}
    for kind in ('cnn', 'cnn_ms', 'cnn_stft', 'cnn_ms_all', 'cnn_mfcc'):
        specs[kind] = {'kind': kind, 'drop_low': None, 'pad_mode': T.PAPER.pad_mode}
    specs[TARED_MODEL] = {'kind': 'cnn_ms', 'drop_low': None, 'pad_mode': T.PAPER.pad_mode,
                          'labels': 'tared-sensor'}
    for k in ABLATION_K:
        if k not in (0, 5):       # k = 5 is cnn_ms, k = 0 is cnn_ms_all
            specs[f'cnn_ms_drop{k}'] = {'kind': 'cnn_ms', 'drop_low': k,
                                        'pad_mode': T.PAPER.pad_mode}
    specs[ZERO_PAD_MODEL] = {'kind': 'cnn_ms', 'drop_low': None, 'pad_mode': 'constant'}
    specs[AIR_MODEL] = {'kind': 'cnn_ms', 'drop_low': None, 'pad_mode': T.PAPER.pad_mode,
                        'air_data': True}
    for kind in ('fnn_ms', 'fnn', 'lpf'):
        specs[kind] = {'kind': kind, 'drop_low': None, 'pad_mode': T.PAPER.pad_mode}
    return specs


def models_needed():
    """``{case: set of model names}``: the models every experiment scores on each case."""
    needed = {case: set(REPORT_MODELS) | set(METHODS.values()) | {ZERO_PAD_MODEL, TARED_MODEL,
                                                                   AIR_MODEL}
              for case in CASES}
    for case in ABLATION_CASES:
        needed[case] |= {ablation_model(k) for k in ABLATION_K}
    return needed


def _train_job(job):
    """Worker: train one model from cached windows and write its model file."""
    import torch
    torch.set_num_threads(1)
    name, spec, data_dir, settings, out = job['name'], job['spec'], job['data_dir'], \
        job['settings'], job['out']
    log = Path(out).with_suffix('.log')
    air = job.get('air_dir') if spec.get('air_data') else None
    if reusable(out, spec, data_dir, settings, air) is None:
        log.unlink(missing_ok=True)

    count = [0]

    def progress(msg):  # everything to the model's log, every 4th line to stderr
        with open(log, 'a') as f:
            f.write(msg + '\n')
        if count[0] % 4 == 0:
            print(msg, file=sys.stderr, flush=True)
        count[0] += 1

    reused = reusable(out, spec, data_dir, settings, air)
    if reused is not None:
        print(f'[train {name}] reusing {out} (same data, settings and seed)', file=sys.stderr,
              flush=True)
        return name, reused
    est, meta = T.train_on_dataset(
        data_dir, spec['kind'], drop_low=-1 if spec['drop_low'] is None else spec['drop_low'],
        pad_mode=spec['pad_mode'],
        epochs=settings['epochs'], seed=settings['seed'], batch_size=settings['batch_size'],
        lr=settings['lr'], stride=settings['train_stride'], threads=1, progress=progress,
        name=name, labels=spec.get('labels', 'reference'), air_data=air)
    meta['name'] = name
    T.save_trained(est, meta, out)
    return name, {k: meta[k] for k in SUMMARY_KEYS}


class _InProcess:
    """A stand-in for the process pool with ``jobs=1``: runs the jobs here, in order."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def map(self, fn, items):
        return map(fn, items)


#: The training facts of each model the report keeps.
SUMMARY_KEYS = ('train_rmse', 'val_rmse', 'train_windows', 'val_windows', 'parameters',
                'train_wall_time_s', 'wall_time_s', 'epochs', 'kind')


def reusable(out, spec, data_dir, settings, air_dir=None):
    """The training summary of an existing model file trained exactly as asked, else None."""
    from grinding_force_estimator.errors import ModelFileError
    from grinding_force_estimator.estimator.model_file import load_model
    if not Path(out).is_file():
        return None
    try:
        model = load_model(out)
    except ModelFileError:
        return None
    meta = model.meta.get('training', {})
    if model.feature_config != T.model_feature_config(spec['kind'], spec['drop_low'],
                                                      spec['pad_mode']):
        return None
    want = {'manifest_sha256': manifest_hash(data_dir), 'kind': spec['kind'],
            'epochs': settings['epochs'] if spec['kind'] != 'lpf' else 0,
            'seed': settings['seed'], 'batch_size': settings['batch_size'],
            'lr': settings['lr'], 'stride': settings['train_stride']}
    if any(meta.get(k) != v for k, v in want.items()):
        return None
    if meta.get('labels', 'reference') != spec.get('labels', 'reference'):
        return None
    if bool(meta.get('air_windows')) != bool(spec.get('air_data')):
        return None
    if spec.get('air_data') and meta.get('air_data_sha256') != manifest_hash(air_dir):
        return None
    return {k: meta.get(k) for k in SUMMARY_KEYS}


def pool(jobs):
    """``jobs`` spawned worker processes, or this process for ``jobs=1``."""
    if jobs == 1:
        return _InProcess()
    return concurrent.futures.ProcessPoolExecutor(
        max_workers=jobs, mp_context=multiprocessing.get_context('spawn'))


def _eval_job(job):
    """Worker: evaluate a set of model files on one dataset's test trials."""
    from grinding_force_estimator.estimator.model_file import load_model
    ests = {name: load_model(path) for name, path in job['models'].items()}
    trials = load_trials(job['data_dir'], split='test')
    result, series = E.evaluate_trials(ests, trials, stride=job['stride'], keep_series=True)
    keep = {n: s for n, s in series.items() if n in job['keep_series']}
    return job['case'], result, keep


def cache_features(data1, specs, settings, train_trials):
    """Compute and cache the training and validation windows of every model in ``specs``
    (in this process, before the workers start)."""
    tr, va = split_validation(train_trials)
    for name, spec in specs.items():
        if spec['kind'] != 'lpf':
            config = T.model_feature_config(spec['kind'], spec['drop_low'], spec['pad_mode'])
            labels = spec.get('labels', 'reference')
            for group in (tr, va):
                if group:
                    cached_window_set(data1, with_labels(group, labels), config,
                                        settings['train_stride'], labels=labels)


def train_models(specs, data1, air_dir, train_trials, settings, models_dir, jobs, progress):
    """Train every model of ``specs`` on ``data1`` into ``models_dir`` (reusing files trained
    exactly so), then the fused estimator, which wraps :data:`AIR_MODEL` (no training of its
    own). Returns ``(paths {name: Path}, training {name: summary})``."""
    progress(f'[reproduce] training {len(specs)} models on {data1} with {jobs} job(s), '
             f'{settings["epochs"]} epochs')
    training = {}
    paths = {name: models_dir / f'{name}.npz' for name in specs}
    job_list = [{'name': n, 'spec': s, 'data_dir': str(data1), 'settings': settings,
                 'out': str(paths[n]), 'air_dir': str(air_dir)} for n, s in specs.items()]
    with pool(jobs) as workers:
        for name, info in workers.map(_train_job, job_list):
            training[name] = info
            progress(f'[reproduce] trained {name}: train RMSE '
                     f'{fmt_n(info["train_rmse"])}, val RMSE {fmt_n(info["val_rmse"])} '
                     f'({info["train_wall_time_s"]:.0f} s)')
    from grinding_force_estimator.estimator.model_file import load_model
    fused, fmeta = fuse(load_model(paths[AIR_MODEL]), data1, train_trials,
                          settings['train_stride'], progress=progress)
    paths['fused'] = models_dir / 'fused.npz'
    T.save_trained(fused, fmeta, paths['fused'])
    training['fused'] = {k: fmeta.get(k) for k in SUMMARY_KEYS + (
        'air_level_n', 'label_min_n', 'label_max_n', 'spindle_hz_range', 'lateral_max_n')}
    training['fused']['fusion'] = fused.fusion.to_dict()
    return paths, training


def evaluate_models(dirs, paths, settings, jobs, progress, extra=()):
    """Score the models of :func:`models_needed` and the models named in ``extra`` on the test
    trials of every case. Returns ``(results {case: evaluate_trials result}, series {case:
    {trial: signals}})``."""
    needed = {case: names | set(extra) for case, names in models_needed().items()}
    show = {}
    eval_jobs = []
    for case, name in CASES.items():
        names = read_manifest(dirs[name])['trials']
        test = [entry_fields(e, dirs[name] / 'manifest.json')[0] for e in names
                if e.get('split') == 'test']
        show[case] = test[: max(1, len(test))]
        eval_jobs.append({'case': case, 'data_dir': str(dirs[name]),
                          'models': {m: str(paths[m]) for m in sorted(needed[case])},
                          'stride': settings['eval_stride'], 'keep_series': show[case]})
    results, series = {}, {}
    with pool(jobs) as workers:
        for case, result, keep in workers.map(_eval_job, eval_jobs):
            results[case], series[case] = result, keep
            progress(f'[reproduce] evaluated case {case}: ' + ', '.join(
                f'{m} {result[m]["overall"]["rmse"]:.3f}' for m in REPORT_MODELS))
    return results, series
