"""Simulated signals shared by the test modules, computed once per test session (cached).

Everything is made from the simulator's 'profile' trials (several contacts per trial at known
contact times, with the honest sensor model), so the bag tests use realistic signals without
any large file in the repository.
"""

import functools

import numpy as np

from grinding_force_estimator.sim.scenarios import (TrialSpec, profile_duration_s, run_trial,
                                                    step_profile)
from grinding_force_estimator.sim.sensor import SensorParams

#: Force levels [N] of the contacts of the detection trials: 24 contacts, light ones included.
DETECTION_LEVELS = ((0.5, 6.5, 1.0, 3.0), (0.7, 2.0, 5.0, 0.5), (4.0, 0.6, 1.5, 6.0),
                    (0.8, 3.5, 0.5, 2.5), (5.5, 1.2, 0.9, 4.5), (0.5, 2.2, 6.5, 0.75))


@functools.lru_cache(maxsize=None)
def profile_trial(levels, seed, hold_s=1.5, air_s=1.0, transition_s=0.001):
    """One simulated 'profile' trial, a contact per entry of ``levels`` (a tuple of force
    levels [N] or of tuples of levels: steps within a contact), cut at its tare.

    Returns a dict: ``stamps`` int64 [ns], ``wrist``, ``reference`` ``[shape=(n, 6)]``,
    ``contact_force`` [N], ``contacts`` (the metadata's true contact times) and the
    ``metadata``. Do not modify the arrays (shared by the session).
    """
    contacts = tuple(step_profile(lv if isinstance(lv, tuple) else (lv,), hold_s,
                                  transition_s) for lv in levels)
    spec = TrialSpec(kind='profile', contacts=contacts, seed=seed, sensor=SensorParams(),
                     force_command_n=0.0, air_s=air_s,
                     duration_s=profile_duration_s(contacts, air_s=air_s))
    r = run_trial(spec)
    k0 = int(np.searchsorted(r.stamps_ns, r.metadata['tare_ns'])) + 1
    out = {'stamps': r.stamps_ns[k0:], 'wrist': r.wrist[k0:], 'reference': r.reference[k0:],
           'contact_force': r.contact_force[k0:], 'contacts': r.metadata['contacts'],
           'metadata': r.metadata}
    for v in out.values():
        if isinstance(v, np.ndarray):
            v.setflags(write=False)
    return out


def air_trial(seconds=12.0, seed=5):
    """The tool in the air only, spindle running (the in-air part of a trial after the last
    contact): wrist and reference ``[shape=(n, 6)]`` and stamps."""
    t = profile_trial((1.0,), seed, hold_s=1.0, air_s=seconds)
    end = int(np.searchsorted(t['stamps'], t['contacts'][-1]['end_ns'])) + 500
    return {'stamps': t['stamps'][end:], 'wrist': t['wrist'][end:],
            'reference': t['reference'][end:]}
