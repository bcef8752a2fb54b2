"""SafetyController: every mode and transition, the watchdog in stamps, retract, hold, the force
limit latch, refused inputs, catch-up of lost robot states. Pure: no rclpy, no DDS, no sleeps.

Defaults unless a test says otherwise: period 1 ms, watchdog 15 ms in robot-state stamps,
force limit 30 N (a force-limit retract clears below 24 N), retract 5 mm.
"""

import math

import numpy as np
import pytest

from grinding_force_estimator.control import ImpedanceController
from grinding_force_estimator.control.impedance import GRAVITY, HoldLaw
from grinding_force_estimator.control.config import ControllerConfig
from grinding_force_estimator.control.safety import (AHEAD_NS, CONTROL, FORCE_LIMIT, HOLD,
                                                     MODES, NEVER_NS, RETRACT, WAITING,
                                                     WATCHDOG, SafetyController)
from grinding_force_estimator.errors import ConfigError, InputError
from grinding_force_estimator.demo.letter import sample_path

MS = 1_000_000
T0 = 7_000 * MS          # stamps start here (any clock; only differences matter)


def _ns(k):
    return T0 + k * MS


class Robot:
    """Drives a :class:`SafetyController` one robot state per ``period`` (default 1 ms)."""

    def __init__(self, period_ns=MS, **config):
        self.m = SafetyController(ControllerConfig(**config))
        self.period_ns = period_ns
        self.k = -1
        self.pos = np.array([0.001, -0.002, 0.0])

    def state(self, force=None, force_age_ns=0, pos=None, k=None):
        """Next state (or state ``k``); first the force message ``force`` [N] stamped
        ``force_age_ns`` before it (None: no force message). Returns the Command."""
        self.k = self.k + 1 if k is None else k
        stamp = T0 + self.k * self.period_ns
        if force is not None:
            self.m.on_force(force, stamp - force_age_ns)
        if pos is not None:
            self.pos = np.asarray(pos, dtype=float)
        return self.m.step(stamp, self.pos)

    def states(self, n, force=None, force_age_ns=0):
        return [self.state(force, force_age_ns) for _ in range(n)]

    @property
    def stamp(self):
        return T0 + self.k * self.period_ns


def reach(mode):
    """A Robot in ``mode``: 'waiting', 'control', 'retract watchdog', 'retract force limit',
    'hold' (after a watchdog retract) or 'hold force limit' (after a force-limit one)."""
    r = Robot()
    r.state()
    if mode == 'waiting':
        return r
    r.states(5, force=2.0)
    if mode == 'control':
        return r
    if mode in ('retract force limit', 'hold force limit'):
        r.state(force=31.0)
        if mode == 'hold force limit':
            r.state(force=5.0)
    else:
        r.states(16)                       # the 16th state after the last force trips
        if mode == 'hold':
            r.state(force=2.0)
    return r


def test_reach_gives_the_named_modes():
    for name, mode, reason in (('waiting', WAITING, ''), ('control', CONTROL, ''),
                               ('retract watchdog', RETRACT, WATCHDOG),
                               ('retract force limit', RETRACT, FORCE_LIMIT),
                               ('hold', HOLD, ''), ('hold force limit', HOLD, '')):
        m = reach(name).m
        assert (m.mode, m.retract_reason) == (mode, reason), name
    assert set(MODES) == {WAITING, CONTROL, RETRACT, HOLD}


def _state(force=None, age_ms=0.0):
    return ('state', force, int(age_ms * MS))


# (start, event, mode after, reasons of the transitions in that event)
TRANSITIONS = [
    ('waiting', _state(), WAITING, []),                               # no force yet
    ('waiting', _state(2.0, age_ms=16), WAITING, []),                 # a stale force
    ('waiting', _state(2.0, age_ms=15), CONTROL, ['fresh force']),    # at the timeout: fresh
    ('waiting', _state(2.0), CONTROL, ['fresh force']),
    ('waiting', _state(31.0), RETRACT, ['fresh force', FORCE_LIMIT]),  # two in one period
    ('waiting', ('force command',), WAITING, []),
    ('waiting', ('target',), WAITING, []),
    ('control', _state(2.0), CONTROL, []),
    ('control', _state(30.0), CONTROL, []),                           # at the limit: no trip
    ('control', _state(30.0 + 1e-9), RETRACT, [FORCE_LIMIT]),
    ('control', _state(2.0, age_ms=15.000001), RETRACT, [WATCHDOG]),
    ('control', ('target',), CONTROL, []),
    ('control', ('path',), CONTROL, []),
    ('control', ('force command',), CONTROL, []),
    ('retract watchdog', _state(), RETRACT, []),                      # still no force
    ('retract watchdog', _state(2.0, age_ms=16), RETRACT, []),
    ('retract watchdog', _state(2.0), HOLD, ['watchdog cleared']),
    ('retract watchdog', _state(31.0), RETRACT, ['watchdog cleared', FORCE_LIMIT]),
    ('retract watchdog', ('target',), RETRACT, []),
    ('retract watchdog', ('path',), RETRACT, []),
    ('retract watchdog', ('force command',), RETRACT, []),
    ('retract force limit', _state(31.0), RETRACT, []),
    ('retract force limit', _state(24.0), RETRACT, []),               # 0.8 limit: latched
    ('retract force limit', _state(23.999), HOLD, ['force limit cleared']),
    ('retract force limit', _state(5.0, age_ms=16), RETRACT, []),     # low but stale
    ('retract force limit', ('force command',), RETRACT, []),
    ('hold', _state(), HOLD, []),                  # no watchdog in hold: the force goes stale
    ('hold', _state(2.0), HOLD, []),               # a fresh force alone does not resume
    ('hold', _state(30.5, age_ms=500), RETRACT, [FORCE_LIMIT]),      # the last force, stale
    ('hold', ('target',), CONTROL, ['target']),
    ('hold', ('path',), CONTROL, ['path']),
    ('hold', ('force command',), CONTROL, ['force command']),
    ('hold force limit', _state(2.0), HOLD, []),
    ('hold force limit', ('force command',), CONTROL, ['force command']),
]


@pytest.mark.parametrize('start, event, after, reasons', TRANSITIONS,
                         ids=[f'{s}-{e[0]}{e[1:] if e[0] == "state" else ""}-{a}'
                              for s, e, a, _ in TRANSITIONS])
def test_transition(start, event, after, reasons):
    r = reach(start)
    m = r.m
    before = m.mode
    if event[0] == 'state':
        got = list(r.state(force=event[1], force_age_ns=event[2]).transitions)
    elif event[0] == 'target':
        got = [m.on_target([0.0, 0.0, -0.001])]
    elif event[0] == 'path':
        got = [m.on_path([[0.0, 0.0, -0.001]])]
    else:
        got = [m.on_force_command(4.0)]
    got = [t for t in got if t is not None]
    assert m.mode == after
    assert [t.reason for t in got] == reasons
    modes = [before] + [t.new for t in got]
    assert [t.old for t in got] == modes[:-1] and modes[-1] == after
    if event[0] == 'state':
        assert all(t.stamp_ns == r.stamp for t in got)
    if after == RETRACT:
        assert m.retract_reason in (WATCHDOG, FORCE_LIMIT)
    else:
        assert m.retract_reason == ''


@pytest.mark.parametrize('timeout_s, period_s', [
    (0.015, 0.001),          # the default: trips 16 ms after the last force
    (0.005, 0.001),
    (0.015, 0.0005),
    (0.010, 0.004),          # not a multiple of the period: trips at 12 ms
    (0.001, 0.001),
])
def test_watchdog_trips_on_the_first_state_older_than_the_timeout(timeout_s, period_s):
    period_ns = int(round(period_s * 1e9))
    timeout_ns = int(round(timeout_s * 1e9))
    r = Robot(period_ns=period_ns, watchdog_timeout=timeout_s, period=period_s)
    r.states(10, force=2.0)
    t_force = r.stamp
    assert r.m.mode == CONTROL
    while r.m.mode == CONTROL:
        assert r.stamp - t_force <= timeout_ns         # never before the timeout
        cmd = r.state()
    reaction = r.stamp - t_force
    assert timeout_ns < reaction <= timeout_ns + period_ns
    assert reaction == (timeout_ns // period_ns + 1) * period_ns
    assert [(t.reason, t.stamp_ns) for t in cmd.transitions] == [(WATCHDOG, r.stamp)]
    assert r.m.watchdog_trips == 1


def test_default_watchdog_reaction_is_16_ms_within_the_20_ms_target():
    r = Robot()
    r.states(5, force=2.0)
    t_force = r.stamp
    r.states(15)
    assert r.m.mode == CONTROL and r.stamp - t_force == 15 * MS      # exactly at the timeout
    r.state()
    assert r.m.mode == RETRACT and r.stamp - t_force == 16 * MS <= 20 * MS


@pytest.mark.parametrize('age_ns, mode', [(15 * MS, CONTROL), (15 * MS + 1, RETRACT)])
def test_watchdog_boundary_to_the_nanosecond(age_ns, mode):
    r = Robot()
    r.states(5, force=2.0)
    t_force = r.stamp
    r.states(14)
    r.m.step(t_force + age_ns, r.pos)
    assert r.m.mode == mode
    assert r.m.force_age_ns() == age_ns


def test_watchdog_trips_at_the_state_after_lost_ones():
    """States lost: the state 10 ms after one 10 ms after the last force is one update over
    the 10 periods; the trip is at that state (20 ms after the force), retracting from it."""
    r = Robot()
    r.states(5, force=2.0)
    t_force = r.stamp
    r.state(k=r.k + 10)
    assert r.m.mode == CONTROL and r.m.missed_states == 9
    cmd = r.state(k=r.k + 10)
    assert r.m.mode == RETRACT and r.m.missed_states == 18
    assert [(t.reason, t.stamp_ns - t_force) for t in cmd.transitions] == [(WATCHDOG, 20 * MS)]


def test_force_stamped_more_than_1_s_ahead_counts_as_none():
    r = Robot()
    r.state()
    r.state(force=2.0, force_age_ns=-AHEAD_NS)             # exactly 1 s ahead: clocks disagree
    assert r.m.mode == WAITING and r.m.force_age_ns() == NEVER_NS
    r.state(force=2.0, force_age_ns=-AHEAD_NS + 1)
    assert r.m.mode == CONTROL


def _wall(**kw):
    return SafetyController(ControllerConfig(watchdog_clock='wall', **kw))


@pytest.mark.parametrize('clock, mode', [('stamps', CONTROL), ('wall', RETRACT)])
def test_host_stall_trips_only_the_wall_clock_watchdog(clock, mode):
    """Nothing arrives for 200 ms (the whole host stalled), then the robot's state comes first
    and the force after it, both on continuous stamps: in state stamps the force is one
    period old; on the wall clock it is 200 ms old."""
    m = SafetyController(ControllerConfig(watchdog_clock=clock))
    now = 50_000 * MS                        # the caller's monotonic clock [ns]
    for k in range(30):
        now += MS
        m.on_force(2.0, _ns(k), arrival_ns=now)
        m.step(_ns(k), [0.0, 0.0, 0.0], now_ns=now)
    assert m.mode == CONTROL
    now += 200 * MS
    m.step(_ns(30), [0.0, 0.0, 0.0], now_ns=now)
    assert m.mode == mode and m.watchdog_trips == (mode == RETRACT)


@pytest.mark.parametrize('waited_ns, mode', [(15 * MS, CONTROL), (15 * MS + 1, RETRACT)])
def test_wall_clock_watchdog_ages_by_arrival(waited_ns, mode):
    m = _wall()
    m.on_force(2.0, _ns(0), arrival_ns=10 * MS)
    m.step(_ns(0), [0.0, 0.0, 0.0], now_ns=10 * MS)
    assert m.mode == CONTROL
    m.step(_ns(1), [0.0, 0.0, 0.0], now_ns=10 * MS + waited_ns)    # stamps would say 1 ms
    assert m.mode == mode and m.force_age_ns(10 * MS + waited_ns) == waited_ns


def test_wall_clock_needs_the_injected_clock():
    m = _wall()
    with pytest.raises(InputError, match='on_force needs arrival_ns with watchdog_clock wall'):
        m.on_force(2.0, _ns(0))
    with pytest.raises(InputError, match='step needs now_ns with watchdog_clock wall'):
        m.step(_ns(0), [0.0, 0.0, 0.0])
    assert m.force is None and m.stamp_ns is None


@pytest.mark.parametrize('distance', [0.005, 0.0, 0.02])
@pytest.mark.parametrize('cause', [WATCHDOG, FORCE_LIMIT])
def test_retract_goes_straight_up_from_the_state_at_the_trip(distance, cause):
    r = Robot(retract_distance=distance)
    r.state()
    r.m.on_path([[0.01, 0.0, -0.001]])
    r.states(5, force=2.0)
    trip_pos = [0.003, -0.001, -0.0004]
    if cause == WATCHDOG:
        r.states(15)
        r.state(pos=trip_pos)
    else:
        r.state(force=40.0, pos=trip_pos)
    m = r.m
    assert m.mode == RETRACT and m.retract_reason == cause and m.follower is None
    assert m.position_command.tolist() == [0.003, -0.001, -0.0004 + distance]
    r.states(50, force=2.0 if cause == WATCHDOG else 10.0)
    assert m.mode == HOLD
    assert m.position_command.tolist() == [0.003, -0.001, -0.0004 + distance]


def test_transition_messages_and_levels():
    """The node logs these; test_loop_faults.py finds the 'cleared' line in its log."""
    r = reach('control')
    r.states(15)
    (t,) = r.state().transitions
    assert (t.level, t.message) == ('error', 'watchdog: stop pushing, retracting to '
                                             'z=0.0050 m')
    (t,) = r.state(force=2.0).transitions
    assert (t.level, t.message) == ('warn', 'watchdog cleared: holding the retract height '
                                            'until a new target, path or force command')
    t = r.m.on_target([0.0, 0.0, 0.0])
    assert (t.level, t.message, t.stamp_ns) == ('info', 'new target: force control resumes',
                                                r.stamp)
    (t,) = reach('waiting').state(force=2.0).transitions
    assert t.level == 'debug'


@pytest.mark.parametrize('mode, health', [
    ('waiting', ('WARN', 'waiting for the force (robot state arriving)')),
    ('control', ('OK', 'force control')),
    ('retract watchdog', ('ERROR', 'retracting: watchdog')),
    ('retract force limit', ('ERROR', 'retracting: force limit')),
    ('hold', ('WARN', 'holding after a retract (watchdog): send a target, path or '
                      'force')),
])
def test_health_per_mode(mode, health):
    assert reach(mode).m.health() == health


def test_law_inputs_follow_the_mode():
    """The commands equal an ImpedanceController fed (F, F_cmd) in control, and the
    delay-tolerant HoldLaw in every other mode, with the position command each mode implies;
    each switch starts the new law where the carrier is (the impedance law's DOB continuing
    the last command, the hold law from the nominal weight)."""
    r = Robot(force_command=6.0, max_input_age=0.015, max_speed=10.0)    # no held step, slew
    law = ImpedanceController(r.m.config.gains())
    hold = HoldLaw(r.m.config.gains(), r.m.config.hold_bandwidth)
    expected = []
    pos = r.pos.copy()

    def expect(f, pc, fc):
        expected.append(law.update(pos, f, pc, fc))

    def expect_hold(pc):
        expected.append(hold.update(pos, pc))

    hold.reset(pos)
    home = pos.copy()
    got = [r.state()]
    expect_hold(home)                                           # waiting
    law.reset(pos, expected[-1])
    for _ in range(10):
        got.append(r.state(force=3.0))
        expect(3.0, home, 6.0)                                  # control
    up = home + [0.0, 0.0, 0.005]
    got += r.states(15)
    for _ in range(15):
        expect(3.0, home, 6.0)                                  # still fresh enough
    got += r.states(5)
    hold.reset(pos)
    for _ in range(5):
        expect_hold(up)                                         # retract
    got += r.states(5, force=3.0)
    for _ in range(5):
        expect_hold(up)                                         # hold
    r.m.on_target([0.0, 0.0, -0.001])
    got += r.states(5, force=3.0)
    law.reset(pos, expected[-1])
    for _ in range(5):
        expect(3.0, np.array([0.0, 0.0, -0.001]), 6.0)         # control again
    assert [c.mode for c in got][::5] == ['waiting', 'control', 'control', 'control',
                                          'control', 'control', 'retract', 'hold', 'control']
    for i, (c, e) in enumerate(zip(got, expected)):
        assert np.array_equal(c.force, e), i
        assert c.stamp_ns == _ns(i)
    assert got[0].force[2] == pytest.approx(r.m.config.inertia[2] * GRAVITY)


@pytest.mark.parametrize('value, command, clamped', [
    (5.0, 5.0, 0), (30.0, 30.0, 0), (0.0, 0.0, 0), (-2.0, 0.0, 1), (50.0, 30.0, 1), (7, 7, 0)])
def test_force_command_clamped_to_the_limit(value, command, clamped):
    m = SafetyController()
    assert m.on_force_command(value) is None
    assert m.force_command == command and m.clamped == clamped


def test_initial_force_command_is_limited_silently():
    m = SafetyController(ControllerConfig(force_command=50.0, force_limit_n=20.0))
    assert m.force_command == 20.0 and m.clamped == 0


def _refusals():
    return [
        ('on_force', (math.nan, _ns(0)), 'ignored non-finite force nan'),
        ('on_force', (math.inf, _ns(0)), 'ignored non-finite force inf'),
        ('on_force', (-math.inf, _ns(0)), 'ignored non-finite force -inf'),
        ('on_force_command', (math.nan,), 'ignored non-finite force command nan'),
        ('on_force_command', (math.inf,), 'ignored non-finite force command inf'),
        ('on_target', ([0.0, math.nan, 0.0],), r'ignored non-finite target \[0.0, nan, 0.0\]'),
        ('on_path', ([[0.0, 0.0, 0.0], [0.0, 0.0, math.inf]],),
         'ignored a path with non-finite points'),
        ('step', (_ns(50), [math.nan, 0.0, 0.0]), 'robot state is not finite: position'),
        ('step', (_ns(50), [0.0, 0.0, 0.0], [0.0, -math.inf]), r'velocity \[0.0, -inf\]'),
    ]


@pytest.mark.parametrize('method, args, match', _refusals(), ids=lambda v: str(v)[:30])
@pytest.mark.parametrize('mode', ['control', 'hold'])
def test_non_finite_inputs_refused_counted_state_unchanged(mode, method, args, match):
    m = reach(mode).m
    before = (m.mode, m.force, m.force_stamp_ns, m.force_command, m.position_command.copy(),
              m.stamp_ns, m.law.velocity.copy())
    with pytest.raises(InputError, match=match):
        getattr(m, method)(*args)
    assert m.nonfinite == 1
    after = (m.mode, m.force, m.force_stamp_ns, m.force_command, m.position_command,
             m.stamp_ns, m.law.velocity)
    for b, a in zip(before, after):
        assert np.array_equal(b, a)


@pytest.mark.parametrize('method, args, match', [
    ('on_force_command', ('5',), "force command must be a number \\[N\\], got '5'"),
    ('on_force_command', (True,), 'force command must be a number'),
    ('on_target', ([0.0, 0.0],), r'target must be 3 numbers \(x, y, z\) \[m\], got \[0.0, 0.0\]'),
    ('on_path', ([[0.0, 0.0]],), r'path points must be an \(n, 3\) array'),
    ('step', (float(_ns(50)), [0.0, 0.0, 0.0]), 'stamp_ns must be an integer number of nano'),
    ('step', (_ns(50), [0.0, 0.0]), r'position must be 3 numbers'),
    ('on_force', (2.0, 1.5), 'force stamp_ns must be an integer number of nanoseconds, got 1.5'),
])
def test_malformed_inputs_refused(method, args, match):
    m = reach('control').m
    with pytest.raises(InputError, match=match):
        getattr(m, method)(*args)
    assert m.nonfinite == 0 and m.mode == CONTROL


def test_path_before_the_first_state_is_refused_and_a_target_replaced():
    m = SafetyController()
    with pytest.raises(InputError, match='path ignored: no robot state yet'):
        m.on_path([[0.0, 0.0, 0.0]])
    m.on_target([0.1, 0.1, 0.1])
    m.step(_ns(0), [0.0, 0.0, 0.002])
    assert m.position_command.tolist() == [0.0, 0.0, 0.002] and m.follower is None
    assert m.nonfinite == 0


@pytest.mark.parametrize('feed_rate', [0.005, 0.05])
def test_path_is_followed_at_the_feed_rate_one_period_per_state(feed_rate):
    r = Robot(feed_rate=feed_rate)
    r.states(3, force=2.0)
    start = r.m.position_command.copy()
    pts = np.array([[0.002, 0.0, -0.001], [0.002, 0.002, -0.001], [0.0, 0.0, 0.0]])
    r.m.on_path(pts)
    want = sample_path(start, pts, feed_rate, period_s=0.001)   # the vectorised arithmetic
    got = []
    for _ in range(len(want)):
        r.state(force=2.0)
        got.append(r.m.position_command.copy())
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert r.m.follower.done and r.m.mode == CONTROL
    r.m.on_target([0.0, 0.0, 0.001])
    assert r.m.follower is None


def test_empty_path_keeps_the_command_and_ends_a_hold():
    r = reach('hold')
    cmd = r.m.position_command.copy()
    assert r.m.on_path([]).reason == 'path'
    r.state(force=2.0)
    assert r.m.mode == CONTROL and r.m.position_command.tolist() == cmd.tolist()


def test_a_target_during_a_retract_moves_the_command_but_does_not_end_it():
    r = reach('retract watchdog')
    assert r.m.on_target([0.0, 0.0, -0.002]) is None
    r.state()
    assert r.m.mode == RETRACT and r.m.position_command.tolist() == [0.0, 0.0, -0.002]


@pytest.mark.parametrize('limit', [30.0, 10.0])
def test_force_limit_latch_holds_until_below_80_percent(limit):
    r = Robot(force_limit_n=limit)
    r.states(5, force=1.0)
    r.state(force=limit * 1.5)
    assert r.m.mode == RETRACT and r.m.limit_trips == 1
    r.states(200, force=0.8 * limit)                  # at 80 %: stays latched
    assert r.m.mode == RETRACT and r.m.retract_reason == FORCE_LIMIT
    r.states(100, force=limit * 1.5)                  # still above: one trip, not 101
    assert r.m.limit_trips == 1
    r.state(force=0.8 * limit - 1e-9)
    assert r.m.mode == HOLD and r.m.limit_trips == 1


def test_lost_states_are_one_update_over_their_periods():
    """A lost state: the law runs one update spanning the missed periods (the robot held the
    last command that long), equal to the reference law's update with ``periods=3``; not
    one update per missed period on made-up positions, whose commands never reached the
    robot (the DOB integrated them: wind-up)."""
    r = Robot()
    law = ImpedanceController(r.m.config.gains())
    p = np.array([0.0, 0.0, 0.0])
    law.reset(p)
    for k in range(5):
        r.m.on_force(2.0, _ns(k))
        r.m.step(_ns(k), p)
        law.update(p, 2.0, p, 0.0)
    q = np.array([0.0, 0.0, 0.0003])
    r.m.on_force(2.0, _ns(7))
    cmd = r.m.step(_ns(7), q)                         # 3 periods after _ns(4): 2 missed
    assert np.array_equal(cmd.force, law.update(q, 2.0, p, 0.0, periods=3))
    assert r.m.missed_states == 2 and r.m.state_gaps == 0


@pytest.mark.parametrize('periods, missed, gaps', [(15, 14, 0), (16, 0, 1), (40, 0, 1)])
def test_a_gap_longer_than_the_watchdog_restarts_the_law(periods, missed, gaps):
    r = Robot()
    r.states(5, force=2.0)
    last_u = r.state(force=2.0).force
    q = np.array([0.001, -0.002, 0.0004])
    law = ImpedanceController(r.m.config.gains())
    law.reset(q, last_u)
    r.m.on_force(2.0, r.stamp + periods * MS)
    cmd = r.state(k=r.k + periods, pos=q)
    assert (r.m.missed_states, r.m.state_gaps) == (missed, gaps)
    if gaps:
        assert np.array_equal(cmd.force, law.update(q, 2.0, r.m.position_command, 0.0))
    assert r.m.mode == CONTROL                     # the force came with the state: fresh


@pytest.mark.parametrize('dt_ns', [0, -MS, -5 * MS])
def test_repeated_or_older_states_give_no_command(dt_ns):
    r = reach('control')
    stamp = r.stamp
    u = r.m.law.velocity.copy()
    assert r.m.step(stamp + dt_ns, [0.0, 0.0, 0.0]) is None
    assert r.m.out_of_order_states == 1 and r.m.stamp_ns == stamp
    assert np.array_equal(r.m.law.velocity, u)
    assert r.state().stamp_ns == stamp + MS


def test_raw_force_is_low_passed_at_raw_lowpass_hz():
    """force_source raw: y0 = x0, y[n] = a y[n-1] + (1 - a) x[n], a = exp(-2 pi 5 Hz 1 ms)."""
    m = SafetyController(ControllerConfig(force_source='raw'))
    a = math.exp(-2.0 * math.pi * 5.0 * 1e-3)
    y = None
    for k, x in enumerate([4.0, 0.0, 0.0, 10.0, 10.0]):
        y = x if y is None else a * y + (1 - a) * x
        assert m.on_force(x, _ns(k)) == pytest.approx(y, rel=1e-12)
        assert m.force == pytest.approx(y, rel=1e-12)
    with pytest.raises(InputError, match='non-finite'):
        m.on_force(math.nan, _ns(9))
    assert m.force == pytest.approx(y, rel=1e-12)      # NaN never reached the filter
    assert SafetyController().on_force(4.0, _ns(0)) == 4.0    # estimate: as it comes


def test_commands_are_finite_and_within_the_actuator_limit():
    r = Robot(actuator_limit_n=20.0)
    rng = np.random.default_rng(0)
    for k in range(300):
        cmd = r.state(force=float(rng.uniform(0, 29)), pos=rng.normal(0, 0.01, 3))
        assert np.isfinite(cmd.force).all() and np.abs(cmd.force).max() <= 20.0


def test_bad_config_refused():
    with pytest.raises(ConfigError, match='config must be a ControllerConfig, got dict'):
        SafetyController({'force_limit_n': 30.0})
