"""Synthetic trials and datasets for tests and sanity checks (no simulator needed)."""

import math
from pathlib import Path

import numpy as np

from grinding_force_estimator.estimator.feature_config import SAMPLE_RATE_HZ
from grinding_force_estimator.training.dataset import Trial
from grinding_force_estimator.io import atomic, topics


def synthetic_trial(name='synthetic', seconds=6.0, force_n=2.0, offset_n=0.0, seed=0,
                    split='train', sample_rate_hz=SAMPLE_RATE_HZ):
    """A synthetic trial for tests and sanity checks (no simulator needed).

    The reference force [N] steps from 0 to about ``force_n`` at 1 s with slow wander; the wrist
    signal is the force plus ``offset_n`` and a slow drift, plus a 0.3 N vibration whose
    frequency falls 40 Hz/N from 315 Hz with the force (lagged by a 0.18 s time constant), plus
    0.05 N noise. Contact phase: 1.0 s to the end.
    """
    rng = np.random.default_rng(seed)
    n = int(seconds * sample_rate_hz)
    t = np.arange(n) / sample_rate_hz
    wander = np.cumsum(rng.normal(0.0, 0.02, n))
    wander -= np.linspace(0.0, wander[-1], n)
    force = np.where(t >= 1.0, force_n + 0.6 * np.sin(2 * np.pi * 0.4 * t + seed) + wander, 0.0)
    force = np.clip(force, 0.0, None)
    a = math.exp(-1.0 / (0.18 * sample_rate_hz))
    from scipy.signal import lfilter
    lagged = lfilter([1 - a], [1, -a], force)
    freq = 315.0 - 40.0 * lagged
    phase = 2 * np.pi * np.cumsum(freq) / sample_rate_hz
    drift = 0.3 * (1 - np.exp(-t / 3.0)) * rng.choice([-1.0, 1.0])
    wrist = force + offset_n + drift + 0.3 * np.sin(phase) + rng.normal(0.0, 0.05, n)
    stamps = (np.arange(n) * (1e9 / sample_rate_hz)).astype(np.int64)
    return Trial(name=name, split=split, wrist=wrist, reference=force, stamps_ns=stamps,
                 contact_ns=(int(1e9), int(stamps[-1])),
                 metadata={'z_command_mm': float(force_n), 'seed': seed})


def write_synthetic_dataset(out_dir, n_train=4, n_test=2, seconds=4.0, offset_n=0.0, seed=0):
    """Write a small dataset of :func:`synthetic_trial` bags (``DIR/manifest.json`` and
    ``DIR/{train,test}/<trial>/``), in the simulator's layout; for tests. Returns the Path."""
    from grinding_force_estimator.io import bags
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    entries = []
    for split, count, base in (('train', n_train, 0), ('test', n_test, 1000)):
        for i in range(count):
            name = f'{split}_{i:03d}'
            trial = synthetic_trial(name, seconds=seconds, force_n=1.0 + i % 4,
                                    offset_n=offset_n if split == 'test' else 0.0,
                                    seed=seed + base + i, split=split)
            zeros = np.zeros((trial.wrist.size, 6))
            w, r = zeros.copy(), zeros.copy()
            w[:, 2], r[:, 2] = trial.wrist, trial.reference
            meta = {'z_command_mm': float(i % 4), 'seed': seed + base + i,
                    'contact_phase_ns': list(trial.contact_ns)}
            (out_dir / split).mkdir(exist_ok=True)
            bags.write_bag(out_dir / split / name, {
                topics.WRIST: bags.WrenchSeries(trial.stamps_ns, w, 'ft_sensor'),
                topics.REFERENCE: bags.WrenchSeries(trial.stamps_ns, r, 'worktable')},
                metadata=meta, overwrite=True)
            entries.append({'name': name, 'path': f'{split}/{name}', 'split': split,
                            'metadata': meta})
    atomic.write_json(out_dir / 'manifest.json', {
        'settings': {'synthetic': True, 'seed': seed, 'offset_n': offset_n}, 'trials': entries})
    return out_dir
