"""The 'profile' scenario: force profiles (steps, sweeps) and several contacts per trial at
known contact times; its validation; the same physics as 'hold' up to the retract."""

import numpy as np
import pytest

from grinding_force_estimator.errors import ConfigError, SimulationError
from grinding_force_estimator.sim.scenarios import (TrialSpec, profile_duration_s, run_trial,
                                                    step_profile)
from grinding_force_estimator.sim.sensor import SensorParams


@pytest.fixture(scope='module')
def two_contacts():
    contacts = (step_profile([1.5, 4.5], 1.6), step_profile([3.0], 1.6))
    spec = TrialSpec(kind='profile', contacts=contacts, seed=11, randomise=False,
                     sensor=SensorParams(randomise=False),
                     duration_s=profile_duration_s(contacts))
    return spec, run_trial(spec)


def _idx(r, ns):
    return int(np.searchsorted(r.stamps_ns, ns))


def test_step_profile_and_duration():
    knots = step_profile([2.0, 4.0], 3.0)
    assert knots == ((0.0, 2.0), (3.0, 2.0), (3.001, 4.0), (6.001, 4.0))
    sweep = step_profile([1.0, 5.0], 2.0, transition_s=8.0)
    assert sweep[2] == (10.0, 5.0)
    # tare 0.2 + per contact approach 1.2 + profile + retract 0.3 + air 1.0
    assert profile_duration_s((knots,)) == pytest.approx(0.2 + 1.2 + 6.001 + 0.3 + 1.0)
    with pytest.raises(ConfigError, match='levels_n is empty'):
        step_profile([], 1.0)
    with pytest.raises(ConfigError, match='hold_s=0'):
        step_profile([1.0], 0)


def test_contacts_metadata_and_true_contact_times(two_contacts):
    spec, r = two_contacts
    cs = r.metadata['contacts']
    assert len(cs) == 2
    for i, c in enumerate(cs):
        a, b = _idx(r, c['start_ns']), _idx(r, c['end_ns'])
        # true contact times: no contact force just before the start or just after the end
        assert r.contact_force[a] > 0.0 and r.contact_force[b] > 0.0
        assert r.contact_force[a - 1] == 0.0 and r.contact_force[b + 1] == 0.0
        assert c['start_ns'] <= c['detected_ns'] < c['phase_ns'][0] < c['phase_ns'][1] \
            == c['retract_ns'] < c['end_ns']
        assert c['profile'] == [list(k) for k in spec.contacts[i]]
    # in the air between the contacts: no contact at all, reference ~0
    gap = slice(_idx(r, cs[0]['end_ns']) + 1, _idx(r, cs[1]['start_ns']))
    assert gap.stop - gap.start > 500                  # at least air_s - retract time
    assert np.all(r.contact_force[gap] == 0.0)
    assert np.abs(r.reference[gap, 2]).max() < 1e-9
    assert r.metadata['contact_start_ns'] == cs[0]['detected_ns']
    assert r.metadata['contact_phase_ns'] == [cs[0]['phase_ns'][0], cs[1]['phase_ns'][1]]


def test_reference_follows_each_level(two_contacts):
    _, r = two_contacts
    cs = r.metadata['contacts']
    for c, levels in ((cs[0], [(1.6, 1.5), (3.201, 4.5)]), (cs[1], [(1.6, 3.0)])):
        for t_end, level in levels:
            k = _idx(r, c['detected_ns'] + int(t_end * 1e9))
            got = r.reference[k - 400:k, 2].mean()       # the last 0.4 s of the level
            assert got == pytest.approx(level, rel=0.05, abs=0.05), (level, got)
    # the spindle slows at the higher level and speeds up again after the retract
    hz = r.spindle_hz
    k1 = _idx(r, cs[0]['detected_ns'] + int(1.5e9))
    k2 = _idx(r, cs[0]['detected_ns'] + int(3.1e9))
    assert hz[k1] > hz[k2] + 50.0
    assert hz[_idx(r, cs[1]['start_ns']) - 1] > 300.0


def test_profile_matches_hold_until_the_retract():
    hold = run_trial(TrialSpec(force_command_n=3.0, duration_s=3.0, seed=4, randomise=True,
                               sensor=None))
    prof = run_trial(TrialSpec(kind='profile', contacts=(((0.0, 3.0), (1.5, 3.0)),), seed=4,
                               randomise=True, sensor=None, duration_s=3.5))
    c = prof.metadata['contacts'][0]
    assert c['detected_ns'] == hold.metadata['contact_start_ns']
    k = _idx(prof, c['retract_ns'])
    for name in ('wrist', 'reference', 'spindle_hz', 'force_command', 'z_command'):
        np.testing.assert_array_equal(getattr(prof, name)[:k], getattr(hold, name)[:k])
    assert prof.force_command[k + 150] < 3.0 * 0.6        # retracting: command ramps down


def test_profile_validation():
    with pytest.raises(ConfigError, match="contacts applies to kind 'profile'"):
        TrialSpec(kind='hold', contacts=(((0, 1), (1, 1)),))
    with pytest.raises(ConfigError, match='contacts is empty'):
        TrialSpec(kind='profile')
    with pytest.raises(ConfigError, match='strictly increasing'):
        TrialSpec(kind='profile', contacts=(((0, 1), (2, 1), (1, 2)),))
    with pytest.raises(ConfigError, match=r'forces \[1.0, -2.0\]'):
        TrialSpec(kind='profile', contacts=(((0, 1), (2, -2)),))
    with pytest.raises(ConfigError, match='last knot time must be > 0'):
        TrialSpec(kind='profile', contacts=(((0, 1),),))
    with pytest.raises(ConfigError, match='expected one sequence'):
        TrialSpec(kind='profile', contacts=((1, 2, 3),))
    with pytest.raises(ConfigError, match='retract_m=0.2'):
        TrialSpec(kind='profile', contacts=(((0, 1), (1, 1)),), retract_m=0.2)
    with pytest.raises(ConfigError, match='air_s must be'):
        TrialSpec(kind='profile', contacts=(((0, 1), (1, 1)),), air_s=-1)


def test_too_short_for_the_schedule_names_the_need():
    contacts = (step_profile([2.0], 1.0), step_profile([2.0], 1.0))
    spec = TrialSpec(kind='profile', contacts=contacts, duration_s=3.0, randomise=False)
    with pytest.raises(SimulationError, match=r'1 of 2 contacts .* needs about 7.2 s'):
        run_trial(spec)
