"""The paper's datasets as rosbag2 directories: ``gfe simulate`` and the reproduction pipeline.

Layout of ``out_dir``::

    manifest.json               settings (a caller reuses the dataset when they match) and one
                                entry per trial: name, path (relative), split, metadata
    train/<trial>/              rosbag2 directories (bags.write_bag), one per trial
    test/<trial>/
    hysteresis.json             (dataset 'hysteresis' only) residual per push, mean, variance

Datasets: ``data1`` plain grinding; ``data2`` a software offset ``offset_n`` (default 2 N) added
to the wrist force.z; ``data3`` the same offset from a weight present at tare time (the sensor
model's ``tare_weight_n``: the wrist reads low by it); ``data4`` linear XY motion ``xy_m``
(default +2 cm x, -3 cm y) after contact; ``hysteresis`` the paper's nine alternating ~100 N
pushes, ``train_per_command + test_per_command`` trials (all in ``test/``); ``continuous``
(not the paper's) Data1's grinding and sensor model with forces that cover a range
continuously (:data:`CONTINUOUS_DEFAULTS`): every training trial steps (or sweeps slowly)
through ``levels_per_contact`` random force levels per contact, drawn from ``force_bands_n``,
over ``contacts_per_trial`` contacts (air between them, the true contact times in each trial's
``metadata['contacts']``); the test trials hold each of ``test_levels_n`` (force command, z 0)
``test_per_level`` times, for per-level errors.

Every trial's seed derives from (seed, dataset, z command index, split, index), so the same
settings give bit-identical messages, whatever ``jobs``.
"""

import json
import math
import multiprocessing
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from grinding_force_estimator.control.impedance import N_PER_MM
from grinding_force_estimator.errors import ConfigError, GfeError
from grinding_force_estimator.io import atomic

DATASETS = ('data1', 'data2', 'data3', 'data4', 'hysteresis', 'continuous')
MANIFEST = 'manifest.json'
FORMAT = 'gfe-dataset/1'
PAPER_HYSTERESIS = {'mean_n': 4.31, 'variance_n2': 1.54}
_DS_ID = {name: i + 1 for i, name in enumerate(DATASETS)}

DEFAULTS = {
    'train_per_command': 15,
    'test_per_command': 5,
    'duration_s': 8.0,
    'seed': 0,
    'offset_n': None,          # None -> 2.0 N for data2/data3, 0 otherwise
    'drift_rate_n_per_s': 0.0,
    'xy_m': None,              # None -> (0.02, -0.03) for data4, (0, 0) otherwise
    'z_commands_mm': (-2.0, -1.0, 0.0, 1.0, 2.0),
    'force_command_n': None,   # None -> scenarios.DEFAULT_FORCE_N
    'storage': 'mcap',
    'randomise': True,
    'control_force': 'true',
    'mu_range': None,          # None -> physics.SESSION_MU_RANGE (one stone on one material)
}

#: Settings of the ``continuous`` dataset (its own keys: the paper's datasets keep
#: :data:`DEFAULTS`, so their manifests are unchanged). Forces [N], times [s].
CONTINUOUS_DEFAULTS = {
    'train_trials': 40,
    'force_bands_n': ((0.5, 6.5),),   # training levels: a band drawn evenly, uniform within
    'levels_per_contact': 3,
    'hold_s': 3.0,                    # per level (the first includes the 1 s settle)
    'transition_s': 0.001,            # between levels: 1 ms = a step, seconds = a sweep
    'contacts_per_trial': 1,
    'air_s': 1.0,                     # in the air after each retract
    'test_levels_n': (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0, 5.5, 6.0, 6.5),
    'test_per_level': 2,
    'test_duration_s': 8.0,
    'seed': 0,
    'offset_n': 0.0,
    'drift_rate_n_per_s': 0.0,
    'storage': 'mcap',
    'randomise': True,
    'control_force': 'true',
    'mu_range': None,
}
#: The recommended calibration recording (issue 13, docs/calibration.md): one random level
#: per trial, held 7.4 s (6.4 s of contact phase, as Data1), 80 trials, levels from 0.4 N to
#: 1 N above the working range's 6.5 N (the estimate shrinks towards the middle near the ends
#: of its training labels).
CALIBRATION_SETTINGS = {'train_trials': 80, 'force_bands_n': ((0.4, 7.5),),
                        'levels_per_contact': 1, 'hold_s': 7.4, 'test_per_level': 2}
#: Lowest force of a level [N]: below about 0.25 N the unbalance lifts the tool off.
MIN_LEVEL_N = 0.25


def _mu_range(mu_range):
    """The friction range ``[low, high]`` of a setting (None: ``physics.SESSION_MU_RANGE``)."""
    if mu_range is None:
        from grinding_force_estimator.sim.physics import SESSION_MU_RANGE
        mu_range = SESSION_MU_RANGE
    try:
        out = [float(v) for v in mu_range]
    except (TypeError, ValueError):
        raise ConfigError(f'mu_range={mu_range!r}: expected two numbers') from None
    if len(out) != 2 or not 0.0 < out[0] <= out[1] <= 1.5:
        raise ConfigError(f'mu_range={mu_range!r}: expected (low, high) with '
                          '0 < low <= high <= 1.5')
    return out


def _resolve_continuous(settings):
    unknown = set(settings) - set(CONTINUOUS_DEFAULTS)
    if unknown:
        raise ConfigError(f'unknown continuous-dataset setting(s) {sorted(unknown)}; known: '
                          f'{sorted(CONTINUOUS_DEFAULTS)}')
    s = dict(CONTINUOUS_DEFAULTS)
    s.update({k: v for k, v in settings.items() if v is not None})
    for key in ('train_trials', 'levels_per_contact', 'contacts_per_trial', 'test_per_level',
                'seed'):
        v = s[key]
        low = 1 if key in ('levels_per_contact', 'contacts_per_trial') else 0
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
            raise ConfigError(f'{key}={v!r}: expected an int >= {low}')
        s[key] = int(v)
    for key in ('hold_s', 'transition_s', 'air_s', 'test_duration_s', 'offset_n',
                'drift_rate_n_per_s'):
        v = s[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f'{key}={v!r}: expected a finite number')
        s[key] = float(v)
    if s['hold_s'] <= 0 or s['transition_s'] <= 0 or s['air_s'] < 0:
        raise ConfigError(f"hold_s={s['hold_s']!r}, transition_s={s['transition_s']!r}: "
                          f"expected > 0; air_s={s['air_s']!r}: expected >= 0")
    if not 2.0 <= s['test_duration_s'] <= 600.0:
        raise ConfigError(f"test_duration_s={s['test_duration_s']!r}: expected 2..600 s")
    try:
        bands = [[float(lo), float(hi)] for lo, hi in s['force_bands_n']]
        levels = [float(v) for v in s['test_levels_n']]
    except (TypeError, ValueError):
        raise ConfigError(f"force_bands_n={s['force_bands_n']!r} / test_levels_n="
                          f"{s['test_levels_n']!r}: expected (low, high) pairs / numbers "
                          '[N]') from None
    if not bands:
        raise ConfigError('force_bands_n is empty: expected at least one (low, high) band')
    for lo, hi in bands:
        if not (math.isfinite(lo) and math.isfinite(hi)) or not MIN_LEVEL_N <= lo <= hi <= 20:
            raise ConfigError(f'force band ({lo:g}, {hi:g}) N: expected {MIN_LEVEL_N} <= low '
                              '<= high <= 20')
    for v in levels:
        if not math.isfinite(v) or not MIN_LEVEL_N <= v <= 20:
            raise ConfigError(f'test level {v!r} N: expected {MIN_LEVEL_N}..20 N')
    if len(set(levels)) != len(levels):
        raise ConfigError(f'test_levels_n={levels!r}: expected distinct values')
    s['force_bands_n'], s['test_levels_n'] = bands, levels
    if s['train_trials'] + s['test_per_level'] * len(levels) == 0:
        raise ConfigError('train_trials + test_per_level * len(test_levels_n) must be > 0')
    s['mu_range'] = _mu_range(s['mu_range'])
    if s['storage'] not in ('mcap', 'sqlite3'):
        raise ConfigError(f"storage={s['storage']!r}: expected 'mcap' or 'sqlite3'")
    if s['control_force'] not in ('true', 'wrist'):
        raise ConfigError(f"control_force={s['control_force']!r}: expected 'true' or 'wrist'")
    s['randomise'] = bool(s['randomise'])
    s['dataset'] = 'continuous'
    s['format'] = FORMAT
    return s


def continuous_levels(settings):
    """The training force levels [N] of the resolved ``continuous`` ``settings``: per training
    trial, ``contacts_per_trial`` lists of ``levels_per_contact`` levels. Every band gets the
    same share of the levels (a shuffled, balanced assignment), uniform within the band."""
    s = settings
    rng = np.random.default_rng(np.random.SeedSequence([s['seed'], _DS_ID['continuous'], 0,
                                                        2]))
    per_trial = s['contacts_per_trial'] * s['levels_per_contact']
    total = s['train_trials'] * per_trial
    bands = np.asarray(s['force_bands_n'], dtype=float)
    which = rng.permutation(np.resize(np.arange(len(bands)), total))
    u = rng.uniform(0.0, 1.0, total)
    levels = np.round(bands[which, 0] + u * (bands[which, 1] - bands[which, 0]), 4)
    return levels.reshape(s['train_trials'], s['contacts_per_trial'],
                          s['levels_per_contact']).tolist()


def resolve_settings(name, **settings):
    """The full, JSON-serialisable settings of dataset ``name`` (defaults filled in).

    Raises ConfigError naming any bad value or unknown setting.
    """
    from grinding_force_estimator.sim.scenarios import DEFAULT_FORCE_N, hysteresis_duration_s
    if name not in DATASETS:
        raise ConfigError(f'dataset={name!r}: expected one of {DATASETS}')
    if name == 'continuous':
        return _resolve_continuous(settings)
    unknown = set(settings) - set(DEFAULTS)
    if unknown:
        raise ConfigError(f'unknown dataset setting(s) {sorted(unknown)}; known: '
                          f'{sorted(DEFAULTS)}')
    s = dict(DEFAULTS)
    s.update({k: v for k, v in settings.items() if v is not None})
    if s['offset_n'] is None:
        s['offset_n'] = 2.0 if name in ('data2', 'data3') else 0.0
    if s['xy_m'] is None:
        s['xy_m'] = (0.02, -0.03) if name == 'data4' else (0.0, 0.0)
    if s['force_command_n'] is None:
        s['force_command_n'] = DEFAULT_FORCE_N
    s['mu_range'] = _mu_range(s['mu_range'])
    for key in ('train_per_command', 'test_per_command', 'seed'):
        v = s[key]
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise ConfigError(f'{key}={v!r}: expected an int >= 0')
        s[key] = int(v)
    if s['train_per_command'] + s['test_per_command'] == 0:
        raise ConfigError('train_per_command + test_per_command must be > 0, got 0:0')
    for key in ('duration_s', 'offset_n', 'drift_rate_n_per_s', 'force_command_n'):
        v = s[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f'{key}={v!r}: expected a finite number')
        s[key] = float(v)
    if name == 'hysteresis':
        s['duration_s'] = round(hysteresis_duration_s(9), 3)
    if not 2.0 <= s['duration_s'] <= 600.0:
        raise ConfigError(f"duration_s={s['duration_s']!r}: expected 2..600 s")
    try:
        s['xy_m'] = [float(v) for v in s['xy_m']]
        s['z_commands_mm'] = [float(v) for v in s['z_commands_mm']]
    except (TypeError, ValueError):
        raise ConfigError(f"xy_m={s['xy_m']!r} / z_commands_mm={s['z_commands_mm']!r}: "
                          'expected numbers') from None
    if len(s['xy_m']) != 2:
        raise ConfigError(f"xy_m={s['xy_m']!r}: expected two values (x, y) [m]")
    if not s['z_commands_mm'] or len(set(s['z_commands_mm'])) != len(s['z_commands_mm']):
        raise ConfigError(f"z_commands_mm={s['z_commands_mm']!r}: expected distinct values")
    for z in s['z_commands_mm']:
        f = s['force_command_n'] - N_PER_MM * z
        if f < MIN_LEVEL_N:
            raise ConfigError(f'z command {z:+g} mm with force_command_n='
                              f"{s['force_command_n']:g} gives {f:.2f} N < {MIN_LEVEL_N} N: the "
                              'unbalance would lift the tool off')
    if s['storage'] not in ('mcap', 'sqlite3'):
        raise ConfigError(f"storage={s['storage']!r}: expected 'mcap' or 'sqlite3'")
    if s['control_force'] not in ('true', 'wrist'):
        raise ConfigError(f"control_force={s['control_force']!r}: expected 'true' or 'wrist'")
    s['randomise'] = bool(s['randomise'])
    s['dataset'] = name
    s['format'] = FORMAT
    return s


def _z_label(z):
    return (f"z{'m' if z < 0 else 'p'}{abs(z):g}mm").replace('.', '_')


def _level_label(f):
    return f'f{f:g}N'.replace('.', '_')


def _continuous_plan(s):
    """The plan of a resolved ``continuous`` dataset (see :data:`CONTINUOUS_DEFAULTS`)."""
    from grinding_force_estimator.sim.scenarios import (TrialSpec, profile_duration_s,
                                                        step_profile)
    from grinding_force_estimator.sim.sensor import SensorParams
    sensor = SensorParams(randomise=s['randomise'], drift_rate_n_per_s=s['drift_rate_n_per_s'],
                          offset_n=s['offset_n'])
    common = dict(dataset='continuous', sensor=sensor, randomise=s['randomise'],
                  control_force=s['control_force'], mu_range=tuple(s['mu_range']))
    plan = []
    ds = _DS_ID['continuous']
    for i, contacts in enumerate(continuous_levels(s)):
        seed = int(np.random.SeedSequence([s['seed'], ds, 0, 0, i]).generate_state(1)[0])
        profiles = tuple(step_profile(levels, s['hold_s'], s['transition_s'])
                         for levels in contacts)
        spec = TrialSpec(kind='profile', split='train', index=i, seed=seed, contacts=profiles,
                         air_s=s['air_s'], force_command_n=0.0,
                         duration_s=profile_duration_s(profiles, air_s=s['air_s']), **common)
        trial = f'continuous_{i:03d}'
        plan.append((trial, f'train/{trial}', spec))
    for li, level in enumerate(s['test_levels_n']):
        for i in range(s['test_per_level']):
            seed = int(np.random.SeedSequence([s['seed'], ds, li + 1, 1, i])
                       .generate_state(1)[0])
            spec = TrialSpec(kind='hold', split='test', index=i, seed=seed, z_command_mm=0.0,
                             force_command_n=level, duration_s=s['test_duration_s'], **common)
            trial = f'continuous_{_level_label(level)}_{i:03d}'
            plan.append((trial, f'test/{trial}', spec))
    return plan


def trial_plan(settings):
    """[(name, relative path, TrialSpec)] for the resolved ``settings``."""
    from grinding_force_estimator.sim.scenarios import TrialSpec
    from grinding_force_estimator.sim.sensor import SensorParams
    name = settings['dataset']
    if name == 'continuous':
        return _continuous_plan(settings)
    s = settings
    sensor_kw = {'randomise': s['randomise'], 'drift_rate_n_per_s': s['drift_rate_n_per_s']}
    if name == 'data2':
        sensor_kw['offset_n'] = s['offset_n']
    elif name == 'data3':
        sensor_kw['tare_weight_n'] = s['offset_n']
    sensor = SensorParams(**sensor_kw)
    plan = []
    n_train, n_test = s['train_per_command'], s['test_per_command']
    if name == 'hysteresis':
        for i in range(n_train + n_test):
            seed = int(np.random.SeedSequence([s['seed'], _DS_ID[name], 0, 1, i])
                       .generate_state(1)[0])
            spec = TrialSpec(kind='hysteresis', dataset=name, split='test', index=i,
                             seed=seed, duration_s=s['duration_s'], sensor=sensor,
                             randomise=s['randomise'], force_command_n=0.0)
            trial = f'hysteresis_{i:03d}'
            plan.append((trial, f'test/{trial}', spec))
        return plan
    for zi, z in enumerate(s['z_commands_mm']):
        for i in range(n_train + n_test):
            split = 'train' if i < n_train else 'test'
            seed = int(np.random.SeedSequence([s['seed'], _DS_ID[name], zi, int(split == 'test'),
                                               i]).generate_state(1)[0])
            spec = TrialSpec(kind='hold', dataset=name, split=split, index=i, seed=seed,
                             z_command_mm=z, force_command_n=s['force_command_n'],
                             duration_s=s['duration_s'], xy_m=tuple(s['xy_m']),
                             sensor=sensor, randomise=s['randomise'],
                             control_force=s['control_force'],
                             mu_range=tuple(s['mu_range']))
            trial = f'{name}_{_z_label(z)}_{i:03d}'
            plan.append((trial, f'{split}/{trial}', spec))
    return plan


def _run_one(job):
    """Worker: simulate one trial and write its bag under ``root``; returns a manifest entry."""
    from grinding_force_estimator.io import bags
    from grinding_force_estimator.sim.scenarios import run_trial
    trial, rel, spec, root, storage = job
    t0 = time.perf_counter()
    result = run_trial(spec)
    meta = dict(result.metadata)
    meta['trial_name'] = trial
    path = Path(root) / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    bags.write_bag(path, result.series(), metadata=meta, storage=storage, overwrite=True)
    return {'name': trial, 'path': rel, 'split': spec.split, 'metadata': meta,
            'cpu_s': round(time.perf_counter() - t0, 3)}


def load_manifest(out_dir):
    """The manifest dict of a dataset directory, or None when there is none (or unreadable)."""
    try:
        with open(Path(out_dir) / MANIFEST) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def is_cached(out_dir, settings):
    """True when ``out_dir`` holds a complete dataset made with exactly ``settings``."""
    man = load_manifest(out_dir)
    if not man or man.get('settings') != json.loads(json.dumps(settings)):
        return False
    return all((Path(out_dir) / t['path'] / 'metadata.yaml').exists() for t in man['trials'])


def _stderr_progress(done, total, entry, elapsed):
    eta = elapsed / done * (total - done) if done else float('nan')
    print(f"\r[{entry['metadata']['dataset']}] {done}/{total} trials  "
          f"({entry['name']})  {elapsed:.0f} s elapsed, ETA {eta:.0f} s", end='',
          file=sys.stderr, flush=True)
    if done == total:
        print(file=sys.stderr, flush=True)


def simulate_dataset(name, out_dir, *, jobs=1, reuse=True, progress=_stderr_progress,
                     **settings) -> Path:
    """Simulate dataset ``name`` into ``out_dir`` and return ``out_dir`` (Path).

    ``settings``: see :data:`DEFAULTS` (train_per_command, test_per_command, duration_s, seed,
    offset_n, drift_rate_n_per_s, xy_m, z_commands_mm, force_command_n, storage, randomise,
    control_force). ``jobs``: worker processes. ``reuse``: return at once when ``out_dir``
    already holds a complete dataset with the same settings. ``progress(done, total, entry,
    elapsed_s)`` after each trial (default: a line on stderr; None for silence).

    The dataset is built in a temporary sibling directory and renamed into place when
    complete; an existing dataset directory at ``out_dir`` is replaced, any other existing
    non-empty directory is refused.
    """
    s = resolve_settings(name, **settings)
    out = Path(out_dir)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ConfigError(f'jobs={jobs!r}: expected an int >= 1')
    if reuse and is_cached(out, s):
        return out
    if out.exists() and (not out.is_dir() or (any(out.iterdir())
                                              and load_manifest(out) is None)):
        raise GfeError(f'{out} exists and is not a gfe dataset directory (no {MANIFEST}); '
                       'refusing to replace it')
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f'.{out.name}.tmp-', dir=out.parent))
    try:
        plan = trial_plan(s)
        jobs_list = [(trial, rel, spec, str(tmp), s['storage']) for trial, rel, spec in plan]
        t0 = time.perf_counter()
        entries = []
        if jobs == 1 or len(jobs_list) == 1:
            iterator = map(_run_one, jobs_list)
            pool = None
        else:
            pool = multiprocessing.get_context('spawn').Pool(min(jobs, len(jobs_list)))
            iterator = pool.imap(_run_one, jobs_list)
        try:
            for entry in iterator:
                entries.append(entry)
                if progress is not None:
                    progress(len(entries), len(jobs_list), entry, time.perf_counter() - t0)
        finally:
            if pool is not None:
                pool.close()
                pool.join()
        elapsed = time.perf_counter() - t0
        manifest = {'format': FORMAT, 'dataset': name, 'settings': s,
                    'elapsed_s': round(elapsed, 2),
                    'trials': [{k: e[k] for k in ('name', 'path', 'split', 'metadata')}
                               for e in entries]}
        if name == 'hysteresis':
            atomic.write_json(tmp / 'hysteresis.json', hysteresis_summary(entries),
                              sort_keys=True)
        atomic.write_json(tmp / MANIFEST, manifest, sort_keys=True)
        atomic.install(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return out


def hysteresis_summary(entries):
    """Residuals per push per trial, their mean and variance (ddof=1) vs the paper's."""
    res = [e['metadata']['hysteresis_residuals_n'] for e in entries]
    flat = np.asarray(res, dtype=float).ravel()
    return {'residuals_n': res, 'trials': [e['name'] for e in entries],
            'mean_n': float(flat.mean()),
            'variance_n2': float(flat.var(ddof=1)) if flat.size > 1 else 0.0,
            'per_trial_mean_n': [float(np.mean(r)) for r in res],
            'pushes': len(res[0]) if res else 0,
            'push_peak_n': entries[0]['metadata']['push_peak_n'] if entries else None,
            'paper': PAPER_HYSTERESIS}

