"""Contact detection from the force level against the simulator's true contact times over 24
contacts at 0.5-6.5 N (light ones included): starts within 12 ms, ends from 28 ms early to
10 ms late (measured: starts -4..+6 ms, ends -18..0 ms; the end is found on the falling
force, a few ms before the tool leaves); steps within a contact, nothing in the air;
streaming (chunked) traces equal a whole-signal trace."""

import numpy as np
import pytest

import sim_signals
from grinding_force_estimator.training import contacts as C
from grinding_force_estimator.errors import InputError

#: Allowed detection error [ms]: start +-, end (early, late).
START_TOLERANCE_MS = 12
END_TOLERANCE_MS = (-28, 10)


def _errors(trial, det):
    true = trial['contacts']
    assert len(det.contacts) == len(true), [c.level_n for c in det.contacts]
    return [(c.start_ns - t['start_ns'], c.end_ns - t['end_ns'])
            for c, t in zip(det.contacts, true)]


@pytest.mark.slow
def test_contact_times_over_24_contacts():
    errors, levels = [], []
    # seeds not used while designing the detector (those were 100-105 and 300-305)
    for k, lv in enumerate(sim_signals.DETECTION_LEVELS):
        t = sim_signals.profile_trial(lv, 800 + k)
        det = C.detect_signal(t['stamps'], t['wrist'], 1000.0)
        errors += _errors(t, det)
        levels += [c.level_n for c in det.contacts]
        # the level is the held force (the contacts hold one level each)
        np.testing.assert_allclose([c.level_n for c in det.contacts], lv, rtol=0.15,
                                   atol=0.12)
    err = np.array(errors) / 1e6
    assert len(errors) >= 20 and min(levels) < 0.6 and max(levels) > 6.0
    assert np.abs(err[:, 0]).max() <= START_TOLERANCE_MS, err[:, 0].round(0).tolist()
    lo, hi = END_TOLERANCE_MS
    assert lo <= err[:, 1].min() and err[:, 1].max() <= hi, err[:, 1].round(0).tolist()
    # no systematic shift either way
    assert abs(err[:, 0].mean()) <= 3 and -12 <= err[:, 1].mean() <= -2, err.mean(axis=0)


@pytest.mark.slow
def test_force_steps_and_several_levels_in_one_contact():
    t = sim_signals.profile_trial(((1.5, 4.5), (6.0, 0.8), 0.5), 821, hold_s=1.5)
    det = C.detect_signal(t['stamps'], t['wrist'], 1000.0)
    err = np.array(_errors(t, det)) / 1e6
    assert np.abs(err[:, 0]).max() <= START_TOLERANCE_MS, err
    assert END_TOLERANCE_MS[0] <= err[:, 1].min() and err[:, 1].max() <= END_TOLERANCE_MS[1], err


@pytest.mark.slow
def test_nothing_in_the_air():
    air = sim_signals.air_trial(20.0, seed=9)
    det = C.detect_signal(air['stamps'], air['wrist'], 1000.0)
    assert det.contacts == [] and 0 < det.sigma_n < 0.05
    # the threshold follows from the false-alarm rate and the bag's length
    assert 4.0 < det.k_hi < 4.6 and 3.2 < det.k_lo < 3.6


def test_streamed_trace_equals_the_whole_signal_and_fz_alone_also_works():
    t = sim_signals.profile_trial(sim_signals.DETECTION_LEVELS[0], 800)
    whole = C.LevelTrace(1000.0)
    whole.add(t['stamps'], t['wrist'])
    ts, lv = whole.finish()
    parts = C.LevelTrace(1000.0)
    for s in range(0, t['stamps'].size, 777):
        parts.add(t['stamps'][s:s + 777], t['wrist'][s:s + 777])
    ts2, lv2 = parts.finish()
    np.testing.assert_array_equal(ts, ts2)
    np.testing.assert_allclose(lv, lv2, rtol=0, atol=1e-12)
    assert ts.size == -(-t['stamps'].size // whole.decimation) and lv.shape == (ts.size, 6)
    # force.z alone (no torques: a 1-axis load cell): the same contacts, coarser starts
    det = C.detect_signal(t['stamps'], t['wrist'][:, 2], 1000.0)
    assert len(det.contacts) == 4


def test_a_rate_that_cannot_carry_the_level_is_refused():
    with pytest.raises(InputError, match=r'a 50 Hz stream cannot carry the force level up to '
                                         r'29\.6 Hz'):
        C.LevelTrace(50.0)
