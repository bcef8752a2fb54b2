"""The reproduction's datasets: Data1..Data4 (cases a-d) and the hysteresis test, simulated
(or reused) under the cache, and their summary and seeds for the report."""

import time
from pathlib import Path

from grinding_force_estimator.training.dataset import manifest_hash, read_manifest
from grinding_force_estimator.errors import GfeError
from grinding_force_estimator.progress import to_stderr
from grinding_force_estimator.experiments.paper import CASES

#: Simulator settings per mode (``sim.datasets.simulate_dataset`` keyword arguments); the
#: datasets' own defaults (15 + 5 trials per z command, 8 s) are the full run's.
SIM_FULL = {'data': {}, 'hysteresis': {'train_per_command': 0, 'test_per_command': 5}}
SIM_QUICK = {'data': {'train_per_command': 2, 'test_per_command': 1, 'duration_s': 4.0},
             'hysteresis': {'train_per_command': 0, 'test_per_command': 1}}


def simulate_datasets(cache_dir, quick, jobs, progress=to_stderr):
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


def dataset_summary(d):
    """A dataset's directory, manifest hash, trials per split and settings (the report)."""
    try:
        m = read_manifest(d)
    except GfeError:
        return {'dir': str(d)}
    splits = {}
    for e in m['trials']:
        splits[e.get('split')] = splits.get(e.get('split'), 0) + 1
    return {'dir': str(d), 'manifest_sha256': manifest_hash(d), 'trials': splits,
            'settings': m.get('settings')}


def dataset_seeds(d):
    """A dataset's settings seed and per-trial seeds (the report)."""
    try:
        m = read_manifest(d)
    except GfeError:
        return None
    seeds = []
    for e in m['trials']:
        meta = e.get('metadata') or {}
        seeds.append(meta.get('seed', e.get('seed')))
    return {'settings_seed': (m.get('settings') or {}).get('seed'), 'trial_seeds': seeds}
