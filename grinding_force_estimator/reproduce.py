"""``gfe reproduce``: the paper's experiments end to end, on simulated data.

Steps (see ``docs/reproduction.md``):

1. simulate Data1..Data4 and the hysteresis test with the simulator's Python API into
   ``OUT/cache/<dataset>/`` (bags whose manifest settings match are reused);
2. train every model on the Data1 training split (1000 epochs, Adam 1e-3, MSE; one seed),
   in ``--jobs`` worker processes of one torch thread each;
3. evaluate every model on the test splits of Data1..Data4 (cases a..d) on the same samples;
4. the low-band deletion ablation (CNN+MS with 0..5 lowest mel bands removed; cases a and c)
   and the frequency-method comparison (raw CNN, STFT, MFCC, MS(all), MS(LC); all cases);
5. write ``OUT/report.json``, ``OUT/tables.md`` and the PNG figures; with ``ship`` also the
   shipped model ``models/cnn_ms.pt`` and ``models/cnn_ms.report.json``.

``quick`` runs the same pipeline on fewer, shorter trials and fewer epochs (a smoke test of
the whole chain, minutes instead of tens of minutes); its numbers are not the paper's test.
"""

import concurrent.futures
import hashlib
import json
import math
import multiprocessing
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from grinding_force_estimator import evaluation as E
from grinding_force_estimator import training as T
from grinding_force_estimator.errors import ConfigError, GfeError

CASES = {'a': 'data1', 'b': 'data2', 'c': 'data3', 'd': 'data4'}
CASE_TITLES = {'a': 'a) Data1: plain grinding', 'b': 'b) Data2: +2 N offset (software)',
               'c': 'c) Data3: 2 N weight at offset acquisition',
               'd': 'd) Data4: XY motion after contact'}
MAIN_MODELS = ('lpf', 'fnn', 'cnn', 'fnn_ms', 'cnn_ms')
MODEL_TITLES = {'lpf': 'LPF', 'fnn': 'FNN', 'cnn': 'CNN', 'fnn_ms': 'FNN+MS',
                'cnn_ms': 'CNN+MS', 'fused': 'fused'}
#: Models of the accuracy tables: the paper's and the fused estimator (issue 8, not the paper).
REPORT_MODELS = MAIN_MODELS + ('fused',)
#: CNN+MS(LC) trained with tared-sensor labels (no reference sensor; issue 8).
TARED_MODEL = 'cnn_ms_tared'
#: CNN+MS(LC) trained with the windows before contact and the in-air recordings as well
#: (:func:`air_dataset`): reads ~0 N in the air. The fused estimator wraps it, and it is the
#: shipped ``models/cnn_ms.pt`` (the demo's model); ``cnn_ms`` stays the paper's training.
AIR_MODEL = 'cnn_ms_air'
#: Force-step trials of the lag test: Data1's sensor model, (trials, duration [s]) per mode.
LAG_TRIALS = {'full': (3, 12.0), 'quick': (2, 8.0)}
LAG_PERIOD_S = 2.0
LAG_MODELS = ('lpf', 'fnn', 'cnn', 'fnn_ms', 'cnn_ms', 'fused')
METHODS = {'cnn': 'cnn', 'cnn_stft': 'cnn_stft', 'cnn_mfcc': 'cnn_mfcc',
           'cnn_ms_all': 'cnn_ms_all', 'cnn_ms_lc': 'cnn_ms'}
METHOD_TITLES = {'cnn': 'CNN', 'cnn_stft': 'CNN+STFT', 'cnn_mfcc': 'CNN+MFCC',
                 'cnn_ms_all': 'CNN+MS(all)', 'cnn_ms_lc': 'CNN+MS(LC)'}
ABLATION_CASES = ('a', 'c')
ABLATION_K = (0, 1, 2, 3, 4, 5)
#: Extra model: CNN+MS(LC) with the package's default zero padding of the STFT frames (the
#: reproduction's spectral models use reflection padding; this shows why).
ZERO_PAD_MODEL = 'cnn_ms_zero_pad'

#: The paper's RMSE [N] (DESIGN-NOTES section 1). Frequency-method values the notes do not give
#: are None; CNN and CNN+MS(LC) are the main table's CNN and CNN+MS, MS(all) is the ablation's
#: "none removed".
PAPER = {
    'rmse': {
        'a': {'lpf': 0.153, 'fnn': 0.107, 'cnn': 0.081, 'fnn_ms': 0.141, 'cnn_ms': 0.147},
        'b': {'lpf': 1.93, 'fnn': 1.49, 'cnn': 1.48, 'fnn_ms': 0.262, 'cnn_ms': 0.272},
        'c': {'lpf': 1.91, 'fnn': 1.57, 'cnn': 1.56, 'fnn_ms': 0.285, 'cnn_ms': 0.286},
        'd': {'lpf': 0.478, 'fnn': 0.376, 'cnn': 0.369, 'fnn_ms': 0.712, 'cnn_ms': 0.655},
    },
    'low_band_deletion': {
        'a': {'0': 0.074, '1': 0.143, '2': 0.170, '3': 0.165, '4': 0.151, '5': 0.147},
        'c': {'0': 1.94, '1': 0.292, '2': 0.275, '3': 0.287, '4': 0.289, '5': 0.286},
    },
    'frequency_methods': {
        case: {'cnn': v['cnn'], 'cnn_stft': None, 'cnn_mfcc': None,
               'cnn_ms_all': {'a': 0.074, 'c': 1.94}.get(case), 'cnn_ms_lc': v['cnn_ms']}
        for case, v in {
            'a': {'cnn': 0.081, 'cnn_ms': 0.147}, 'b': {'cnn': 1.48, 'cnn_ms': 0.272},
            'c': {'cnn': 1.56, 'cnn_ms': 0.286}, 'd': {'cnn': 0.369, 'cnn_ms': 0.655}}.items()},
    'hysteresis': {'pushes': 9, 'push_n': 100.0, 'residual_mean_n': 4.31,
                   'residual_variance_n2': 1.54},
}

#: Settings of the full run and the quick run.
FULL = {'epochs': T.DEFAULT_EPOCHS, 'train_stride': T.DEFAULT_TRAIN_STRIDE, 'eval_stride': 1,
        'batch_size': T.DEFAULT_BATCH_SIZE, 'lr': T.DEFAULT_LR, 'seed': 0, 'quick': False}
QUICK = {'epochs': 200, 'train_stride': 32, 'eval_stride': 8, 'batch_size': 256,
         'lr': T.DEFAULT_LR, 'seed': 0, 'quick': True}


def _progress(msg):
    print(msg, file=sys.stderr, flush=True)


# ----- model specifications -----------------------------------------------------------------
def model_specs(settings):
    """Every model to train: ``{name: {'kind', 'drop_low', 'pad_mode'}}``, longest first."""
    specs = {}
    for kind in ('cnn', 'cnn_ms', 'cnn_stft', 'cnn_ms_all', 'cnn_mfcc'):
        specs[kind] = {'kind': kind, 'drop_low': None, 'pad_mode': T.DEFAULT_PAD_MODE}
    specs[TARED_MODEL] = {'kind': 'cnn_ms', 'drop_low': None, 'pad_mode': T.DEFAULT_PAD_MODE,
                          'labels': 'tared-sensor'}
    for k in ABLATION_K:
        if k not in (0, 5):       # k = 5 is cnn_ms, k = 0 is cnn_ms_all
            specs[f'cnn_ms_drop{k}'] = {'kind': 'cnn_ms', 'drop_low': k,
                                        'pad_mode': T.DEFAULT_PAD_MODE}
    specs[ZERO_PAD_MODEL] = {'kind': 'cnn_ms', 'drop_low': None, 'pad_mode': 'constant'}
    specs[AIR_MODEL] = {'kind': 'cnn_ms', 'drop_low': None, 'pad_mode': T.DEFAULT_PAD_MODE,
                        'air_data': True}
    for kind in ('fnn_ms', 'fnn', 'lpf'):
        specs[kind] = {'kind': kind, 'drop_low': None, 'pad_mode': T.DEFAULT_PAD_MODE}
    return specs


def ablation_model(k):
    """Name of the model of the low-band deletion with ``k`` bands removed."""
    return {0: 'cnn_ms_all', 5: 'cnn_ms'}.get(k, f'cnn_ms_drop{k}')


# ----- the training worker -------------------------------------------------------------------
def _train_job(job):
    """Worker: train one model from cached windows and write its model file."""
    import torch
    torch.set_num_threads(1)
    name, spec, data_dir, settings, out = job['name'], job['spec'], job['data_dir'], \
        job['settings'], job['out']
    log = Path(out).with_suffix('.log')
    air = job.get('air_dir') if spec.get('air_data') else None
    if _reusable(out, spec, data_dir, settings, air) is None:
        log.unlink(missing_ok=True)

    count = [0]

    def progress(msg):  # everything to the model's log, every 4th line to stderr
        with open(log, 'a') as f:
            f.write(msg + '\n')
        if count[0] % 4 == 0:
            print(msg, file=sys.stderr, flush=True)
        count[0] += 1

    reused = _reusable(out, spec, data_dir, settings, air)
    if reused is not None:
        print(f'[train {name}] reusing {out} (same data, settings and seed)', file=sys.stderr,
              flush=True)
        return name, reused
    est, meta = T.train_on_dataset(
        data_dir, spec['kind'], drop_low=spec['drop_low'], pad_mode=spec['pad_mode'],
        epochs=settings['epochs'], seed=settings['seed'], batch_size=settings['batch_size'],
        lr=settings['lr'], stride=settings['train_stride'], threads=1, progress=progress,
        name=name, labels=spec.get('labels', 'reference'), air_data=air)
    meta['name'] = name
    T.save_trained(est, meta, out)
    return name, {k: meta[k] for k in _SUMMARY_KEYS}


class _InProcess:
    """A stand-in for the process pool with ``jobs=1``: runs the jobs here, in order."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def map(self, fn, items):
        return map(fn, items)


_SUMMARY_KEYS = ('train_rmse', 'val_rmse', 'train_windows', 'val_windows', 'parameters',
                 'train_wall_time_s', 'wall_time_s', 'epochs', 'drop_low', 'pad_mode', 'kind')


def _reusable(out, spec, data_dir, settings, air_dir=None):
    """The training summary of an existing model file trained exactly as asked, else None."""
    from grinding_force_estimator.errors import ModelFileError
    from grinding_force_estimator.models import load_model
    if not Path(out).is_file():
        return None
    try:
        meta = load_model(out).meta.get('training', {})
    except ModelFileError:
        return None
    config = T.model_feature_config(spec['kind'], spec['drop_low'], spec['pad_mode'])
    want = {'manifest_sha256': T.manifest_hash(data_dir), 'kind': spec['kind'],
            'drop_low': config.drop_low, 'pad_mode': config.pad_mode,
            'epochs': settings['epochs'] if spec['kind'] != 'lpf' else 0,
            'seed': settings['seed'], 'batch_size': settings['batch_size'],
            'lr': settings['lr'], 'stride': settings['train_stride']}
    if any(meta.get(k) != v for k, v in want.items()):
        return None
    if meta.get('labels', 'reference') != spec.get('labels', 'reference'):
        return None
    if bool(meta.get('air_windows')) != bool(spec.get('air_data')):
        return None
    if spec.get('air_data') and meta.get('air_data_sha256') != T.manifest_hash(air_dir):
        return None
    return {k: meta.get(k) for k in _SUMMARY_KEYS}


def _pool(jobs):
    if jobs == 1:
        return _InProcess()
    return concurrent.futures.ProcessPoolExecutor(
        max_workers=jobs, mp_context=multiprocessing.get_context('spawn'))


def _eval_job(job):
    """Worker: evaluate a set of model files on one dataset's test trials."""
    from grinding_force_estimator.models import load_model
    ests = {name: load_model(path) for name, path in job['models'].items()}
    trials = T.load_trials(job['data_dir'], split='test')
    result, series = E.evaluate_trials(ests, trials, stride=job['stride'], keep_series=True)
    keep = {n: s for n, s in series.items() if n in job['keep_series']}
    return job['case'], result, keep


# ----- datasets --------------------------------------------------------------------------------
#: Simulator settings per mode (``sim.datasets.simulate_dataset`` keyword arguments); the
#: datasets' own defaults (15 + 5 trials per z command, 8 s) are the full run's.
SIM_FULL = {'data': {}, 'hysteresis': {'train_per_command': 0, 'test_per_command': 5}}
SIM_QUICK = {'data': {'train_per_command': 2, 'test_per_command': 1, 'duration_s': 4.0},
             'hysteresis': {'train_per_command': 0, 'test_per_command': 1}}


def simulate_datasets(cache_dir, quick, jobs, progress=_progress):
    """Simulate (or reuse) Data1..Data4 and the hysteresis dataset under ``cache_dir``.

    Returns ``{name: Path}``. Calls :func:`grinding_force_estimator.sim.datasets.
    simulate_dataset`, which returns at once when the directory already holds a dataset made
    with the same settings.
    """
    try:
        from grinding_force_estimator.sim import datasets as D
    except ImportError as exc:
        raise GfeError(f'the simulator (grinding_force_estimator.sim.datasets) is not '
                       f'available: {exc}') from None
    sim = SIM_QUICK if quick else SIM_FULL
    dirs = {}

    def sim_progress(done, total, entry, elapsed):
        if done == total or done % max(1, total // 5) == 0:
            progress(f'[simulate {entry["metadata"].get("dataset")}] {done}/{total} trials '
                     f'({elapsed:.0f} s)')

    for name in list(CASES.values()) + ['hysteresis']:
        kwargs = sim['hysteresis' if name == 'hysteresis' else 'data']
        t0 = time.perf_counter()
        dirs[name] = Path(D.simulate_dataset(name, Path(cache_dir) / name, jobs=jobs,
                                             progress=sim_progress, **kwargs))
        progress(f'[reproduce] dataset {name}: {dirs[name]} ({time.perf_counter() - t0:.0f} s)')
    return dirs


# ----- in-air recordings (the shipped model's extra training data) -----------------------------
#: In-air recordings: trials, duration [s], seed (distinct from the demo's 0 and 12345).
AIR_FULL = {'trials': 8, 'duration_s': 15.0, 'seed': 777}
AIR_QUICK = {'trials': 2, 'duration_s': 6.0, 'seed': 777}
#: Air-move box above the surface [m] and feed range [m/s].
AIR_BOX_XY_M, AIR_Z_RANGE_M, AIR_FEED_M_PER_S = 0.015, (0.002, 0.012), (0.002, 0.02)


def air_dataset(out_dir, trials=8, duration_s=15.0, seed=777, progress=_progress):
    """Simulate (or reuse) in-air recordings as a dataset at ``out_dir`` (``manifest.json`` +
    ``train/<trial>/`` bags, the simulator's layout); returns the Path.

    Each trial: per-trial randomised grinder and wrist sensor (Data1's error model), held
    still 1 s and tared, then random moves 2-12 mm above the workpiece (XY travel, lifts and
    descents, pauses) at 2-20 mm/s with the spindle running; never in contact (a touch raises
    :class:`SimulationError`). The contact phase of every trial starts after its end, so all
    its windows are "before contact" windows (``training.air_end_indices``), labelled with the
    reference force (0 N). This stands for what a user records on a real robot: its moves in
    the air with the spindle on (``docs/calibration.md``).
    """
    from grinding_force_estimator import bags
    from grinding_force_estimator.demo import letter
    from grinding_force_estimator.control import ImpedanceController
    from grinding_force_estimator.errors import SimulationError
    from grinding_force_estimator.sim.physics import GrinderParams, GrindingSim, randomise_params
    from grinding_force_estimator.sim.sensor import FTSensorModel, SensorParams
    out_dir = Path(out_dir)
    settings = {'kind': 'air', 'trials': trials, 'duration_s': duration_s, 'seed': seed,
                'box_xy_m': AIR_BOX_XY_M, 'z_range_m': list(AIR_Z_RANGE_M),
                'feed_m_per_s': list(AIR_FEED_M_PER_S), 'simulator': _lag_key(trials,
                                                                              duration_s)}
    mpath = out_dir / 'manifest.json'
    if mpath.is_file():
        try:
            if json.loads(mpath.read_text()).get('settings') == settings:
                return out_dir
        except ValueError:
            pass
    t0 = time.perf_counter()
    entries = []
    n = int(round(duration_s * 1000))
    for i in range(trials):
        ss = np.random.SeedSequence([seed, i])
        s_par, s_sim, s_sen, s_path = (int(x.generate_state(1)[0]) for x in ss.spawn(4))
        rng = np.random.default_rng(s_path)
        grinder = randomise_params(GrinderParams(), np.random.default_rng(s_par))
        sim = GrindingSim(grinder, seed=s_sim,
                          sensor=FTSensorModel(SensorParams(randomise=True), seed=s_sen))
        ctrl = ImpedanceController()
        u = sim.hold_force()
        s = sim.step(u)
        ctrl.reset(s.position, u)
        start = s.position.copy()
        cmds = [np.repeat(start[None], 1200, axis=0)]
        here = start.copy()
        while sum(c.shape[0] for c in cmds) < n:
            target = here.copy()
            move = rng.integers(3)
            if move == 0:        # XY travel at the current height
                target[:2] = start[:2] + rng.uniform(-AIR_BOX_XY_M, AIR_BOX_XY_M, 2)
            elif move == 1:      # lift or descent
                target[2] = rng.uniform(*AIR_Z_RANGE_M)
            else:                # both
                target[:2] = start[:2] + rng.uniform(-AIR_BOX_XY_M, AIR_BOX_XY_M, 2)
                target[2] = rng.uniform(*AIR_Z_RANGE_M)
            path = letter.sample_path(here, target[None], rng.uniform(*AIR_FEED_M_PER_S))
            cmds += [path, np.repeat(target[None], int(rng.integers(0, 800)), axis=0)]
            here = target
        cmds = np.concatenate(cmds)[:n]
        stamps = np.empty(n, np.int64)
        wrist = np.empty((n, 6))
        ref = np.empty((n, 6))
        for k in range(n):
            if k == 1000:
                sim.tare()
            s = sim.step(u)
            u = ctrl.update(s.position, 0.0, cmds[k], 0.0)
            stamps[k], wrist[k], ref[k] = s.stamp_ns, s.wrist, s.reference
            if s.reference[2] > 0.01:
                raise SimulationError(f'air_dataset: trial {i} touched the workpiece')
        name = f'air_{i:03d}'
        (out_dir / 'train').mkdir(parents=True, exist_ok=True)
        after = int(stamps[-1]) + 1
        meta = {'kind': 'air', 'dataset': 'air', 'seed': s_sim, 'z_command_mm': None,
                'contact_start_ns': None, 'contact_phase_ns': [after, after],
                'grinder': {k: v for k, v in grinder.to_dict().items()
                            if isinstance(v, (int, float))}}
        bags.write_bag(out_dir / 'train' / name, {
            bags.TOPIC_WRIST: bags.WrenchSeries(stamps, wrist, bags.FRAME_WRIST),
            bags.TOPIC_REFERENCE: bags.WrenchSeries(stamps, ref, bags.FRAME_REFERENCE)},
            metadata=meta, overwrite=True)
        entries.append({'name': name, 'path': f'train/{name}', 'split': 'train',
                        'metadata': meta})
        progress(f'[air] {i + 1}/{trials} in-air trials ({time.perf_counter() - t0:.0f} s)')
    _write_atomic(mpath, json.dumps({'settings': settings, 'trials': entries}, indent=1))
    return out_dir


# ----- the reproduction -------------------------------------------------------------------------
def _rounded(x, nd=4):
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def patterns(report):
    """The paper's qualitative claims, checked on ``report``: ``{name: {'holds', 'detail'}}``."""
    r = report['rmse']
    out = {}

    def add(name, ok, detail):
        out[name] = {'holds': bool(ok), 'detail': detail}

    a = r['a']
    add('a: CNN <= FNN <= LPF', a['cnn'] <= a['fnn'] <= a['lpf'],
        f'CNN {a["cnn"]:.3f}, FNN {a["fnn"]:.3f}, LPF {a["lpf"]:.3f} N')
    for case in ('b', 'c'):
        c = r[case]
        for m in ('fnn_ms', 'cnn_ms'):
            add(f'{case}: {MODEL_TITLES[m]} <= 0.25 x LPF', c[m] <= 0.25 * c['lpf'],
                f'{c[m]:.3f} vs 0.25 x {c["lpf"]:.3f} = {0.25 * c["lpf"]:.3f} N')
            add(f'{case}: {MODEL_TITLES[m]} <= 0.3 x CNN', c[m] <= 0.3 * c['cnn'],
                f'{c[m]:.3f} vs 0.3 x {c["cnn"]:.3f} = {0.3 * c["cnn"]:.3f} N')
    add('d: CNN+MS worse than in a', r['d']['cnn_ms'] > r['a']['cnn_ms'],
        f'd {r["d"]["cnn_ms"]:.3f} vs a {r["a"]["cnn_ms"]:.3f} N')
    lb = report['low_band_deletion']['c']
    for k in ABLATION_K[1:]:
        add(f'c: low-band deletion k={k} at least 3x better than k=0',
            3 * lb[str(k)] <= lb['0'], f'k={k} {lb[str(k)]:.3f} vs k=0 {lb["0"]:.3f} N')
    return out


def run(out_dir, quick=False, jobs=2, ship=None, progress=_progress, simulate=None,
        settings=None):
    """Run the reproduction into ``out_dir``; returns the report dict.

    ``ship``: a directory to write ``cnn_ms.pt`` and ``cnn_ms.report.json`` into (the shipped
    model), or None. ``simulate``: ``f(cache_dir, quick, jobs, progress) -> {name: Path}``
    (default :func:`simulate_datasets`). ``settings`` overrides :data:`FULL`/:data:`QUICK`.
    """
    t_run = time.perf_counter()
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ConfigError(f'jobs={jobs!r}: must be an integer >= 1')
    settings = dict(QUICK if quick else FULL, **(settings or {}))
    out_dir = Path(out_dir)
    cache = out_dir / 'cache'
    models_dir = cache / 'models'
    models_dir.mkdir(parents=True, exist_ok=True)
    timings = {}

    # 1. data
    t0 = time.perf_counter()
    dirs = (simulate or simulate_datasets)(cache, quick, jobs, progress)
    timings['simulate_s'] = time.perf_counter() - t0
    data1 = dirs['data1']
    air_dir = air_dataset(cache / 'air', **(AIR_QUICK if quick else AIR_FULL),
                          progress=progress)

    # 2. training (features are computed and cached first, in this process)
    t0 = time.perf_counter()
    specs = model_specs(settings)
    train_trials = T.load_trials(data1, split='train')
    tr, va = T.split_validation(train_trials)
    for name, spec in specs.items():
        if spec['kind'] != 'lpf':
            config = T.model_feature_config(spec['kind'], spec['drop_low'], spec['pad_mode'])
            labels = spec.get('labels', 'reference')
            for group in (tr, va):
                if group:
                    T.cached_window_set(data1, T.with_labels(group, labels), config,
                                        settings['train_stride'], labels=labels)
    del tr, va
    timings['train_features_s'] = time.perf_counter() - t0
    progress(f'[reproduce] training {len(specs)} models on {data1} with {jobs} job(s), '
             f'{settings["epochs"]} epochs')
    t0 = time.perf_counter()
    training = {}
    paths = {name: models_dir / f'{name}.pt' for name in specs}
    job_list = [{'name': n, 'spec': s, 'data_dir': str(data1), 'settings': settings,
                 'out': str(paths[n]), 'air_dir': str(air_dir)} for n, s in specs.items()]
    with _pool(jobs) as pool:
        for name, info in pool.map(_train_job, job_list):
            training[name] = info
            progress(f'[reproduce] trained {name}: train RMSE '
                     f'{_fmt(info["train_rmse"])}, val RMSE {_fmt(info["val_rmse"])} '
                     f'({info["train_wall_time_s"]:.0f} s)')
    # the fused estimator wraps the trained CNN+MS with air windows (no training of its own)
    from grinding_force_estimator.models import load_model
    fused, fmeta = T.fuse(load_model(paths[AIR_MODEL]), data1, train_trials,
                          settings['train_stride'], progress=progress)
    paths['fused'] = models_dir / 'fused.pt'
    T.save_trained(fused, fmeta, paths['fused'])
    training['fused'] = {k: fmeta.get(k) for k in _SUMMARY_KEYS + (
        'air_level_n', 'label_min_n', 'label_max_n', 'spindle_hz_range', 'lateral_max_n',
        'fusion')}
    del train_trials
    timings['train_s'] = time.perf_counter() - t0

    # 3. evaluation: every case, the models it needs
    t0 = time.perf_counter()
    needed = {case: set(REPORT_MODELS) | set(METHODS.values()) | {ZERO_PAD_MODEL, TARED_MODEL,
                                                                   AIR_MODEL}
              for case in CASES}
    for case in ABLATION_CASES:
        needed[case] |= {ablation_model(k) for k in ABLATION_K}
    show = {}
    eval_jobs = []
    for case, name in CASES.items():
        names = T.read_manifest(dirs[name])['trials']
        test = [T._entry_fields(e, dirs[name] / 'manifest.json')[0] for e in names
                if e.get('split') == 'test']
        show[case] = test[: max(1, len(test))]
        eval_jobs.append({'case': case, 'data_dir': str(dirs[name]),
                          'models': {m: str(paths[m]) for m in sorted(needed[case])},
                          'stride': settings['eval_stride'], 'keep_series': show[case]})
    results, series = {}, {}
    with _pool(jobs) as pool:
        for case, result, keep in pool.map(_eval_job, eval_jobs):
            results[case], series[case] = result, keep
            progress(f'[reproduce] evaluated case {case}: ' + ', '.join(
                f'{m} {result[m]["overall"]["rmse"]:.3f}' for m in REPORT_MODELS))
    timings['evaluate_s'] = time.perf_counter() - t0

    # 4. report
    def table(metric, models, cases=CASES):
        return {case: {m: _rounded(results[case][m]['overall'][metric]) for m in models}
                for case in cases}

    report = {
        'schema_version': 1,
        'mode': 'quick' if quick else 'full',
        'rmse': table('rmse', REPORT_MODELS),
        'mae': table('mae', REPORT_MODELS),
        'max_error': table('max_error', REPORT_MODELS),
        'low_band_deletion': {case: {str(k): _rounded(
            results[case][ablation_model(k)]['overall']['rmse']) for k in ABLATION_K}
            for case in ABLATION_CASES},
        'frequency_methods': {case: {meth: _rounded(results[case][m]['overall']['rmse'])
                                     for meth, m in METHODS.items()} for case in CASES},
        'zero_padding': {case: {'cnn_ms_reflect': _rounded(results[case]['cnn_ms']['overall']
                                                           ['rmse']),
                                'cnn_ms_zero_pad': _rounded(
                                    results[case][ZERO_PAD_MODEL]['overall']['rmse'])}
                         for case in CASES},
        'bias': table('bias', REPORT_MODELS),
        'per_trial_rmse': {case: {m: {t: _rounded(v['rmse']) for t, v in
                                      results[case][m]['trials'].items()}
                                  for m in REPORT_MODELS} for case in CASES},
        'tared_sensor_labels': tared_table(results),
        'air_model': {case: {'cnn_ms': _rounded(results[case]['cnn_ms']['overall']['rmse']),
                             AIR_MODEL: _rounded(results[case][AIR_MODEL]['overall']['rmse'])}
                      for case in CASES},
        'paper': PAPER,
        'training': training,
        'settings': {**settings, 'jobs': jobs, 'label': 'reference force.z at the last '
                     'sample of the window', 'window': 512, 'stft_pad_mode': T.DEFAULT_PAD_MODE,
                     'datasets': {n: _dataset_summary(d) for n, d in dirs.items()}},
        'seeds': {'training': settings['seed'],
                  'datasets': {n: _dataset_seeds(d) for n, d in dirs.items()}},
    }
    report['patterns'] = patterns(report)
    report['friction_diagnostic'] = friction_diagnostic(series, dirs)
    t0 = time.perf_counter()
    report['hysteresis'] = hysteresis_summary(dirs.get('hysteresis'),
                                              {m: paths[m] for m in ('lpf', 'cnn_ms')})
    timings['hysteresis_s'] = time.perf_counter() - t0
    t0 = time.perf_counter()
    report['lag'], lag_series = lag_experiment(cache / 'lag', paths, quick, progress)
    timings['lag_s'] = time.perf_counter() - t0

    # 5. figures and files
    t0 = time.perf_counter()
    from grinding_force_estimator import figures
    report['figures'] = figures.make_all(out_dir, report, dirs, series, paths, progress)
    try:
        report['figures']['lag'] = lag_figure(out_dir / 'fig_lag.png', lag_series)
    except Exception as exc:  # noqa: BLE001 - a figure must not lose the numbers
        progress(f'[reproduce] figure lag failed: {type(exc).__name__}: {exc}')
    timings['figures_s'] = time.perf_counter() - t0
    if ship is not None:
        report['shipped_model'] = ship_model(paths[AIR_MODEL], results, dirs, settings, ship,
                                             AIR_MODEL)
    report['timings'] = {k: round(v, 1) for k, v in timings.items()}
    report['run_time_s'] = round(time.perf_counter() - t_run, 1)
    E.write_json(out_dir / 'report.json', report)
    _write_atomic(out_dir / 'tables.md', tables_markdown(report))
    progress(f'[reproduce] wrote {out_dir / "report.json"} and {out_dir / "tables.md"} '
             f'({report["run_time_s"]:.0f} s)')
    return report


def _num(x):
    return '-' if x is None else f'{x:.3f}'


def _fmt(x):
    return '-' if x is None else f'{x:.3f} N'


def _write_atomic(path, text):
    tmp = path.with_name(f'.{path.name}.tmp-{os.getpid()}')
    tmp.write_text(text)
    os.replace(tmp, path)


def _dataset_summary(d):
    try:
        m = T.read_manifest(d)
    except GfeError:
        return {'dir': str(d)}
    splits = {}
    for e in m['trials']:
        splits[e.get('split')] = splits.get(e.get('split'), 0) + 1
    return {'dir': str(d), 'manifest_sha256': T.manifest_hash(d), 'trials': splits,
            'settings': m.get('settings')}


def _dataset_seeds(d):
    try:
        m = T.read_manifest(d)
    except GfeError:
        return None
    seeds = []
    for e in m['trials']:
        meta = e.get('metadata') or {}
        seeds.append(meta.get('seed', e.get('seed')))
    return {'settings_seed': (m.get('settings') or {}).get('seed'), 'trial_seeds': seeds}


# ----- issue 8: tared-sensor labels and lag --------------------------------------------------
def tared_table(results):
    """``[case] {'cnn_ms_reference', 'cnn_ms_tared_sensor', 'ratio'}``: RMSE [N] of CNN+MS(LC)
    trained with reference labels and with tared-sensor labels, and their ratio."""
    out = {}
    for case in CASES:
        ref = results[case]['cnn_ms']['overall']['rmse']
        tared = results[case][TARED_MODEL]['overall']['rmse']
        out[case] = {'cnn_ms_reference': _rounded(ref), 'cnn_ms_tared_sensor': _rounded(tared),
                     'ratio': _rounded(tared / ref) if ref else None}
    return out


def _lag_key(n, duration):
    import inspect
    from grinding_force_estimator.sim import physics, scenarios, sensor
    h = hashlib.sha256(json.dumps({'n': n, 'duration_s': duration, 'period_s': LAG_PERIOD_S,
                                   'version': 1}).encode())
    for mod in (physics, scenarios, sensor):   # a changed simulator invalidates the cache
        h.update(inspect.getsource(mod).encode())
    return h.hexdigest()[:16]


def lag_trials(cache_dir, quick, progress=_progress):
    """Simulate (or reuse from ``cache_dir``) the force-step trials of the lag test.

    Data1's sensor model and per-trial randomisation; the force command alternates 1.5 N /
    4.0 N every :data:`LAG_PERIOD_S`. Returns a list of dicts: ``wrist``, ``reference`` [N]
    force.z ``[shape=(n,)]``, ``steps`` (command-step sample indices), ``seed``.
    """
    from grinding_force_estimator.sim.scenarios import TrialSpec, run_trial
    from grinding_force_estimator.sim.sensor import SensorParams
    n, duration = LAG_TRIALS['quick' if quick else 'full']
    cache_dir = Path(cache_dir)
    path = cache_dir / f'force_step-{_lag_key(n, duration)}.npz'
    if path.is_file():
        with np.load(path) as z:
            return [{'wrist': z[f'wrist{i}'], 'reference': z[f'reference{i}'],
                     'steps': z[f'steps{i}'], 'seed': int(z[f'seed{i}'])} for i in range(n)]
    out = []
    for i in range(n):
        seed = int(np.random.SeedSequence([0, 99, i]).generate_state(1)[0])
        spec = TrialSpec(kind='force_step', dataset='lag', split='test', index=i, seed=seed,
                         duration_s=duration, step_period_s=LAG_PERIOD_S,
                         sensor=SensorParams(randomise=True, drift_rate_n_per_s=0.0))
        t0 = time.perf_counter()
        r = run_trial(spec)
        first = int(np.searchsorted(r.stamps_ns, r.metadata['first_step_ns']))
        period = int(round(LAG_PERIOD_S * 1000))
        steps = np.arange(first, r.stamps_ns.size - period + 1, period, dtype=np.int64)
        out.append({'wrist': r.wrist[:, 2].copy(), 'reference': r.reference[:, 2].copy(),
                    'steps': steps, 'seed': seed})
        progress(f'[lag] force-step trial {i + 1}/{n} ({time.perf_counter() - t0:.0f} s)')
    cache_dir.mkdir(parents=True, exist_ok=True)
    tmp = cache_dir / f'.{path.name}.tmp-{os.getpid()}.npz'
    arrays = {}
    for i, t in enumerate(out):
        arrays.update({f'wrist{i}': t['wrist'], f'reference{i}': t['reference'],
                       f'steps{i}': t['steps'], f'seed{i}': np.int64(t['seed'])})
    np.savez(tmp, **arrays)
    os.replace(tmp, path)
    return out


def lag_experiment(cache_dir, paths, quick, progress=_progress):
    """Step response of every model on the force-step trials (:func:`lag.step_response`
    against the reference force, at the command steps; every step pooled).

    Returns ``(report['lag'], series)``: ``{model: {'delay_50_s', 'delay_90_s', 'overshoot',
    'steps'}}`` plus ``'trials'``, ``'period_s'``, ``'seeds'``; ``series`` the first trial's
    signals for :func:`lag_figure`.
    """
    from grinding_force_estimator.lag import step_response
    from grinding_force_estimator.models import load_model
    trials = lag_trials(cache_dir, quick, progress)
    result = {'trials': len(trials), 'period_s': LAG_PERIOD_S,
              'seeds': [t['seed'] for t in trials]}
    series = {'reference': trials[0]['reference'], 'steps': trials[0]['steps']}
    for name in LAG_MODELS:
        est = load_model(paths[name])
        rows = []
        for k, t in enumerate(trials):
            stop = int(t['steps'][-1]) + int(round(LAG_PERIOD_S * 1000))
            full = np.full(t['wrist'].size, np.nan)
            full[est.warmup_samples:] = est.estimate_signal(t['wrist'])
            if k == 0:
                series[name] = full
            r = step_response(t['reference'][:stop], full[:stop], t['steps'])
            rows += r['per_step']
        if rows:
            result[name] = {key: _rounded(float(np.mean([row[key] for row in rows])))
                            for key in ('delay_50_s', 'delay_90_s', 'overshoot')}
        else:
            result[name] = {'delay_50_s': None, 'delay_90_s': None, 'overshoot': None}
        result[name]['steps'] = len(rows)
        progress(f'[lag] {name}: {result[name]}')
    return result, series


def lag_figure(path, series):
    """Estimates vs reference around the first up-step of the first force-step trial."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    steps = series['steps']
    k = 1 if len(steps) > 1 else 0
    a, b = max(0, int(steps[k]) - 500), int(steps[k]) + 1500
    t = (np.arange(a, b) - int(steps[k])) / 1000.0
    fig, ax = plt.subplots(figsize=(9.0, 4.5))
    ax.plot(t, series['reference'][a:b], color='0.6', lw=0.8, label='reference')
    for name in LAG_MODELS:
        ax.plot(t, series[name][a:b], lw=1.2 if name in ('fused', 'lpf') else 0.8,
                label=MODEL_TITLES[name])
    ax.axvline(0.0, color='k', lw=0.5, ls=':')
    ax.set_xlabel('time after the force-command step [s]')
    ax.set_ylabel('force.z [N]')
    ax.set_title('Force step 1.5 N -> 4 N: estimates vs reference')
    ax.legend(ncol=4, fontsize=8)
    fig.tight_layout()
    path = Path(path)
    tmp = path.with_name(f'.{path.stem}.tmp-{os.getpid()}.png')
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)
    return path.name


# ----- diagnostics ----------------------------------------------------------------------------
def friction_diagnostic(series, dirs, models=('fnn_ms', 'cnn_ms', 'lpf')):
    """How much of each model's error the per-trial friction coefficient explains.

    The spindle's speed drop, hence the vibration frequency, depends on the friction torque
    mu * F * r, not on F: from frequency alone, a trial with a low mu looks like a lighter
    force. For each case and model: the RMSE [N]; the correlation between the trial's relative
    bias mean(estimate - reference) / mean(reference) and mu; and the RMSE after scaling each
    trial's estimate by c / mu_trial, c one constant fitted over all trials of the case (an
    oracle that knows each trial's mu; a diagnostic, not an estimator). Also, per case, the
    rms of the label's own vibration (reference minus its zero-phase 20 Hz low-pass), an
    error floor no smooth estimate can get below.
    """
    out = {}
    for case, name in CASES.items():
        if case not in series or not series[case]:
            continue
        mus = {}
        for e in T.read_manifest(dirs[name])['trials']:
            mu = ((e.get('metadata') or {}).get('grinder') or {}).get('mu')
            if mu is not None:
                mus[e.get('name') or Path(e['path']).name] = float(mu)
        names = [n for n in sorted(series[case]) if n in mus]
        if len(names) < 3:
            continue
        ref_all = np.concatenate([series[case][n]['reference'] for n in names])
        smooth = np.concatenate([_smooth(series[case][n]['reference'], series[case][n]['end'])
                                 for n in names])
        case_out = {'mu_range': [_rounded(min(mus[n] for n in names)),
                                 _rounded(max(mus[n] for n in names))],
                    'label_vibration_rms': _rounded(float(np.sqrt(np.mean(
                        (ref_all - smooth) ** 2))))}
        for m in models:
            est = [series[case][n][m] for n in names]
            ref = [series[case][n]['reference'] for n in names]
            mu = np.array([mus[n] for n in names])
            rel_bias = np.array([np.mean(e - r) / max(np.mean(r), 1e-6)
                                 for e, r in zip(est, ref)])
            scaled = np.concatenate([e / u for e, u in zip(est, mu)])
            r_all = np.concatenate(ref)
            c = float(np.dot(scaled, r_all) / np.dot(scaled, scaled))
            e_all = np.concatenate(est)
            case_out[m] = {
                'rmse': _rounded(float(np.sqrt(np.mean((e_all - r_all) ** 2)))),
                'corr_rel_bias_mu': _rounded(float(np.corrcoef(rel_bias, mu)[0, 1])),
                'rmse_mu_oracle': _rounded(float(np.sqrt(np.mean((c * scaled - r_all) ** 2))))}
        out[case] = case_out
    return out


def _smooth(reference, end):
    """Zero-phase 20 Hz low-pass of a label series sampled at window ends ``end``."""
    from scipy.signal import butter, sosfiltfilt
    step = int(end[1] - end[0]) if len(end) > 1 else 1
    fs = 1000.0 / step
    if len(reference) < 32 or fs <= 40.0:
        return np.asarray(reference, dtype=float)
    return sosfiltfilt(butter(2, 20.0, fs=fs, output='sos'), reference)


def ideal_physics_check(out_dir, epochs=300, jobs=2, progress=_progress):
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
    tests = {n: T.load_trials(d, 'test') for n, d in dirs.items()}
    rmse = {}
    for kind in ('lpf', 'cnn', 'cnn_ms', 'cnn_ms_all'):
        est, meta = T.train_on_dataset(dirs['data1'], kind, epochs=epochs,
                                       progress=lambda m: None)
        rmse[kind] = {'train_rmse': _rounded(meta['train_rmse']),
                      'val_rmse': _rounded(meta['val_rmse'])}
        for case, n in (('a', 'data1'), ('c', 'data3')):
            r = E.evaluate_trials({kind: est}, tests[n], stride=4)
            rmse[kind][case] = _rounded(r[kind]['overall']['rmse'])
        progress(f'[ideal check] {kind}: {rmse[kind]}')
    result = {'settings': kw, 'epochs': epochs, 'eval_stride': 4, 'rmse': rmse,
              'run_time_s': round(time.perf_counter() - t0, 1)}
    E.write_json(out_dir / 'ideal_check.json', result)
    return result


# ----- hysteresis ---------------------------------------------------------------------------
def hysteresis_summary(data_dir, model_paths=None):
    """Residual after each release of the hysteresis trials (the simulator's per-push
    ``hysteresis_residuals_n``: sign x mean of wrist - true force.z over the last 0.3 s of each
    rest), their mean and variance (ddof=1), beside the paper's; ``None`` without a dataset."""
    if data_dir is None:
        return None
    manifest = T.read_manifest(data_dir)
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
            'residuals_n': {k: [_rounded(r) for r in v] for k, v in per_trial.items()},
            'residual_mean_n': _rounded(float(flat.mean())) if flat.size else None,
            'residual_variance_n2': _rounded(float(flat.var(ddof=1))) if flat.size > 1
            else None,
            'paper': PAPER['hysteresis']}


# ----- tables -----------------------------------------------------------------------------
def _cell(ours, paper):
    o = '-' if ours is None else f'{ours:.3f}'
    p = '-' if paper is None else f'{paper:.3f}'
    return f'{o} ({p})'


def tables_markdown(report):
    """Our tables beside the paper's (in parentheses), in the paper's layout."""
    lines = [f'# Reproduction ({report["mode"]} run)', '',
             'RMSE [N] against the reference force over the contact phase of the test trials; '
             'ours first, the paper\'s in parentheses. Models trained on Data1 only.', '',
             '## Table: RMSE of the estimators, cases a) to d)', '',
             '| case | ' + ' | '.join(MODEL_TITLES[m] for m in REPORT_MODELS) + ' |',
             '|---|' + '---|' * len(REPORT_MODELS)]
    for case in CASES:
        lines.append(f'| {CASE_TITLES[case]} | ' + ' | '.join(
            _cell(report['rmse'][case].get(m), PAPER['rmse'][case].get(m))
            for m in REPORT_MODELS) + ' |')
    lines += ['', 'fused: the low-passed wrist force minus a bias learned from CNN+MS trained '
              'with in-air windows, applied only once it is judged an offset (above 8x the MS '
              'model\'s validation RMSE; withdrawn below 4x, a later change of the decision '
              'faded over 0.2 s) (not in the paper; no paper value).']
    lines += ['', '## Table: low-band deletion (CNN+MS, k lowest mel bands removed), RMSE [N]',
              '', '| case | ' + ' | '.join('none' if k == 0 else str(k) for k in ABLATION_K)
              + ' |', '|---|' + '---|' * len(ABLATION_K)]
    for case in ABLATION_CASES:
        lines.append(f'| {case}) | ' + ' | '.join(
            _cell(report['low_band_deletion'][case][str(k)],
                  PAPER['low_band_deletion'][case][str(k)]) for k in ABLATION_K) + ' |')
    lines += ['', '## Table: frequency-analysis methods, RMSE [N] (paper values where the '
              'design notes give them)', '',
              '| case | ' + ' | '.join(METHOD_TITLES[m] for m in METHODS) + ' |',
              '|---|' + '---|' * len(METHODS)]
    for case in CASES:
        lines.append(f'| {case}) | ' + ' | '.join(
            _cell(report['frequency_methods'][case][m], PAPER['frequency_methods'][case][m])
            for m in METHODS) + ' |')
    lines += ['', '## MAE and maximum error [N] (ours)', '',
              '| case | ' + ' | '.join(f'{MODEL_TITLES[m]} MAE / max' for m in REPORT_MODELS)
              + ' |', '|---|' + '---|' * len(REPORT_MODELS)]
    for case in CASES:
        lines.append(f'| {case}) | ' + ' | '.join(
            f'{report["mae"][case][m]:.3f} / {report["max_error"][case][m]:.3f}'
            for m in REPORT_MODELS) + ' |')
    lines += ['', '## STFT framing padding (CNN+MS(LC)), RMSE [N]', '',
              '| case | reflection padding (used) | zero padding |', '|---|---|---|']
    for case in CASES:
        z = report['zero_padding'][case]
        lines.append(f'| {case}) | {z["cnn_ms_reflect"]:.3f} | {z["cnn_ms_zero_pad"]:.3f} |')
    am = report.get('air_model')
    if am:
        lines += ['', '## CNN+MS(LC) trained with in-air windows (the fused estimator\'s and the '
                  'shipped model), RMSE [N]', '',
                  '| case | CNN+MS (contact windows, paper) | CNN+MS + air windows |',
                  '|---|---|---|']
        for case in CASES:
            lines.append(f'| {case}) | {_num(am[case]["cnn_ms"])} | '
                         f'{_num(am[case][AIR_MODEL])} |')
    ts = report.get('tared_sensor_labels')
    if ts:
        lines += ['', '## Training without a reference sensor (CNN+MS(LC)), RMSE [N]', '',
                  '| case | reference labels | tared-sensor labels | ratio |', '|---|---|---|---|']
        for case in CASES:
            z = ts[case]
            lines.append(f'| {case}) | {_num(z["cnn_ms_reference"])} | '
                         f'{_num(z["cnn_ms_tared_sensor"])} | {_num(z["ratio"])} |')
    lag = report.get('lag')
    if lag:
        lines += ['', f'## Lag: force steps 1.5 N <-> 4 N every {lag["period_s"]:g} s '
                  f'({lag["trials"]} trials), relative to the reference sensor', '',
                  '| model | delay 50 % [s] | delay 90 % [s] | overshoot | steps |',
                  '|---|---|---|---|---|']
        for m in LAG_MODELS:
            z = lag[m]
            lines.append(f'| {MODEL_TITLES[m]} | {_num(z["delay_50_s"])} | '
                         f'{_num(z["delay_90_s"])} | {_num(z["overshoot"])} | {z["steps"]} |')
    h = report.get('hysteresis')
    if h:
        lines += ['', '## Hysteresis test (nine alternating 100 N pushes)', '',
                  f'Residual after release: mean {_fmt(h.get("residual_mean_n"))}, variance '
                  f'{"-" if h.get("residual_variance_n2") is None else h["residual_variance_n2"]}'
                  f' N^2 (paper: mean 4.31 N, variance 1.54).']
    lines += ['', '## The paper\'s claims on this run', '']
    for name, p in report['patterns'].items():
        lines.append(f'- [{"x" if p["holds"] else " "}] {name}: {p["detail"]}')
    lines.append('')
    return '\n'.join(lines)


# ----- the shipped model -------------------------------------------------------------------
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
