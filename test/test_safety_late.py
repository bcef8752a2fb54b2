"""SafetyController on a busy host: late and stale inputs injected with the stamps (and the
wall clock) the node would pass. Pure: no rclpy, no DDS, no sleeps.

What a busy PC does to the loop (issue 21): the force sample used by a control step gets old
(the estimator's process waited for a CPU), robot states are lost while the controller's
process waited, a backlog arrives at once. Proven here: a stale step is held (carrier kept
where it is, path paused, no force feedback), so the actuator command does not drift while the
force is stale (the law fed the stale force does: the overshoot of the issue); lost states are
one update over their periods; repeated late steps retract with the reason in the transition
(the node logs it) and in the health (the diagnostics); runaway motion retracts; the position
command is bounded in speed and workspace.
"""

import numpy as np
import pytest

from grinding_force_estimator.control import ImpedanceController
from grinding_force_estimator.control.config import ControllerConfig
from grinding_force_estimator.control.safety import (CONTROL, HOLD, LATE_STEPS,
                                                     POSITION_ERROR, RETRACT, VELOCITY_LIMIT,
                                                     WAITING, SafetyController)

MS = 1_000_000
T0 = 9_000 * MS
CONTACT = np.array([0.0, 0.0, -0.00006])        # 3 N into a 50 kN/m surface at z = 0


def _control(**config):
    """A SafetyController in force control at CONTACT, force command 3 N, the force fresh
    (3 N) for 200 periods; returns it and the next period index."""
    m = SafetyController(ControllerConfig(force_command=3.0, **config))
    for k in range(200):
        m.on_force(3.0, T0 + k * MS)
        m.step(T0 + k * MS, CONTACT)
    assert m.mode == CONTROL
    return m, 200


def test_a_stale_force_holds_the_step_and_the_command_does_not_wind_up():
    """100 ms without a new force (the last one read 0 N: before the touch-down) at a 3 N
    command: the held steps keep the actuator command constant (within 0.5 N of the last
    fresh one);
    the plain law fed that stale force for 100 periods moves its command by more than 5 N
    (pressing on: the overshoot the safety layer now prevents)."""
    m, k0 = _control(watchdog_timeout=0.2)
    m.on_force(0.0, T0 + (k0 - 1) * MS)
    law = ImpedanceController(m.config.gains())
    law.reset(CONTACT, m._last_u)
    u_fresh = m.step(T0 + k0 * MS, CONTACT).force
    plain = []
    held = []
    for k in range(k0 + 1, k0 + 100):
        held.append(m.step(T0 + k * MS, CONTACT).force)
        plain.append(law.update(CONTACT, 0.0, CONTACT, 3.0))
    assert m.mode == CONTROL and m.held_steps == 90               # ages 11..100 ms held
    assert m.hold_position.tolist() == CONTACT.tolist()
    held = np.array(held)
    # ages up to max_input_age (10 ms) still feed the stale force back (< 0.5 N), then constant
    assert np.abs(held - u_fresh).max() < 0.5 and np.ptp(held[9:], axis=0).max() < 0.01
    assert np.abs(np.array(plain) - u_fresh).max() > 5.0
    level, message = m.health()
    assert level == 'WARN' and 'step held' in message and 'max_input_age 0.01 s' in message


def test_held_steps_pause_the_path_and_resume_it():
    m, k = _control(watchdog_timeout=0.2)
    m.on_path([[0.01, 0.0, CONTACT[2]]])
    for _ in range(5):
        m.on_force(3.0, T0 + k * MS)
        m.step(T0 + k * MS, CONTACT)
        k += 1
    x = m.position_command[0]
    assert x == pytest.approx(5 * 0.005 * 1e-3)
    t_force = T0 + (k - 1) * MS
    for _ in range(30):                                 # no force: ages 1..30 ms
        m.step(T0 + k * MS, CONTACT)
        k += 1
    # fresh for 10 ms (ages 1..10: the path goes on), held for 20 (paused)
    assert m.position_command[0] == pytest.approx(x + 10 * 0.005 * 1e-3)
    assert m.held_steps == 20 and m.mode == CONTROL
    m.on_force(3.0, T0 + k * MS)
    m.step(T0 + k * MS, CONTACT)
    assert m.hold_position is None and m.health() == ('OK', 'force control')
    assert m.position_command[0] == pytest.approx(x + 11 * 0.005 * 1e-3)
    assert T0 + k * MS - t_force == 31 * MS


def test_wall_clock_ages_hold_too():
    """watchdog_clock wall: the age is the injected monotonic clock minus the arrival."""
    m = SafetyController(ControllerConfig(watchdog_clock='wall', watchdog_timeout=0.05,
                                          force_command=3.0))
    now = 50_000 * MS
    m.on_force(3.0, 0, arrival_ns=now)
    m.step(T0, CONTACT, now_ns=now)
    assert m.mode == CONTROL and m.held_steps == 0
    m.step(T0 + MS, CONTACT, now_ns=now + 11 * MS)            # 11 ms since it arrived
    assert m.held_steps == 1 and m.hold_position is not None


def test_repeated_late_steps_retract_with_the_reason():
    """A force 20 ms old on every step (the estimator's process keeps falling behind; the
    watchdog at 0.2 s as in the demo does not trip): 250 held periods in the 1 s window ->
    retract 'late steps', logged at error level with the count; cleared when the inputs are
    timely again (half the fraction) -> hold, which needs a new command."""
    m, k = _control(watchdog_timeout=0.2)
    trans = []
    for _ in range(400):
        m.on_force(3.0, T0 + (k - 20) * MS)
        trans += m.step(T0 + k * MS, CONTACT).transitions
        k += 1
        if m.mode != CONTROL:
            break
    assert m.mode == RETRACT and m.retract_reason == LATE_STEPS and m.late_trips == 1
    (t,) = trans
    assert (t.reason, t.level) == (LATE_STEPS, 'error')
    assert '251 of the last 1000 control periods late (inputs older than 0.01 s)' in t.message
    assert m.health() == ('ERROR', 'retracting: late steps')
    assert m.position_command[2] == pytest.approx(CONTACT[2] + 0.005)
    for _ in range(2000):                     # timely force again: the window empties
        m.on_force(3.0, T0 + k * MS)
        m.step(T0 + k * MS, CONTACT)
        k += 1
        if m.mode != RETRACT:
            break
    assert m.mode == HOLD and m.late_fraction <= 0.125
    assert 'holding after a retract (late steps)' in m.health()[1]
    m.on_force_command(3.0)
    assert m.mode == CONTROL


def test_lost_states_count_as_late_and_a_storm_of_them_retracts():
    """States 30 ms apart (the controller's process got the CPU every 30 ms): each state is
    one update over 30 periods; 29 of each 30 periods are late -> retract 'late steps'."""
    m, k = _control(watchdog_timeout=0.2)
    k -= 1                                              # the last state's index
    for _ in range(20):
        k += 30
        m.on_force(3.0, T0 + k * MS)
        m.step(T0 + k * MS, CONTACT)
        if m.mode != CONTROL:
            break
    assert m.mode == RETRACT and m.retract_reason == LATE_STEPS
    assert m.missed_states == 29 * 9 and m.late_periods == 29 * 9


def test_one_late_step_is_held_but_does_not_retract():
    """A single 100 ms stall of the estimator (what this VM's hypervisor does now and then):
    held, 10 % of the window late, no retract."""
    m, k = _control(watchdog_timeout=0.2)
    t_force = T0 + (k - 1) * MS
    for _ in range(100):
        m.step(T0 + k * MS, CONTACT)
        k += 1
    assert m.held_steps == 90 and m.mode == CONTROL
    m.on_force(3.0, T0 + k * MS)
    m.step(T0 + k * MS, CONTACT)
    assert m.mode == CONTROL and m.late_fraction == pytest.approx(0.09)
    assert T0 + k * MS - t_force == 101 * MS


@pytest.mark.parametrize('speed, reason', [(0.3, VELOCITY_LIMIT), (0.05, POSITION_ERROR)])
def test_runaway_motion_retracts(speed, reason):
    """The carrier rising (the loaded run of the issue: +494 mm in 4 s) with fresh force:
    faster than velocity_limit (0.1 m/s), or farther than max_position_error (20 mm) from its
    command -> retract with that reason; the commands stay within the actuator limit."""
    m, k = _control()
    z = CONTACT[2]
    for _ in range(1000):
        z += speed * 1e-3
        m.on_force(0.0, T0 + k * MS)
        cmd = m.step(T0 + k * MS, [0.0, 0.0, z])
        k += 1
        assert np.abs(cmd.force).max() <= m.config.actuator_limit_n
        if m.mode != CONTROL:
            break
    assert m.mode == RETRACT and m.retract_reason == reason
    assert (m.velocity_trips, m.position_error_trips) == \
        ((1, 0) if reason == VELOCITY_LIMIT else (0, 1))


def test_the_position_command_moves_at_most_max_speed_within_the_workspace():
    m = SafetyController(ControllerConfig(max_speed=0.01, workspace_high=(0.5, 0.5, 0.02)))
    m.step(T0, [0.0, 0.0, 0.0])
    m.on_target([0.3, 0.0, 1.0])                        # z above the workspace: clipped
    assert m.position_command.tolist() == [0.3, 0.0, 0.02] and m.clamped == 1
    sp = [m.setpoint.copy()]
    for k in range(1, 50):
        m.step(T0 + k * MS, [0.0, 0.0, 0.0])
        sp.append(m.setpoint.copy())
    steps = np.linalg.norm(np.diff(sp, axis=0), axis=1)
    assert steps.max() == pytest.approx(0.01 * 1e-3) and m.mode == WAITING
    m.step(T0 + 60 * MS, [0.0, 0.0, 0.0])                  # 11 periods in one update
    assert np.linalg.norm(m.setpoint - sp[-1]) == pytest.approx(11 * 0.01 * 1e-3)
    m.on_path([[0.0, 0.0, 0.0]])
    assert m.follower.speed == 0.005                        # feed_rate below max_speed
    fast = SafetyController(ControllerConfig(max_speed=0.002))
    fast.step(T0, [0.0, 0.0, 0.0])
    fast.on_path([[0.01, 0.0, 0.0]])
    assert fast.follower.speed == 0.002                     # feed_rate clamped to it


@pytest.mark.parametrize('inputs, message', [
    ((), 'waiting for force and robot state'),
    (('force',), 'waiting for the robot state (force arriving)'),
    (('state',), 'waiting for the force (robot state arriving)'),
    (('old force', 'state'), 'waiting for a fresh force: force and robot state arrive, but '
     'the force is 2.000 s older than the robot state (> watchdog_timeout 0.015 s, '
     'watchdog_clock stamps)'),
    (('ahead force', 'state'), 'waiting for a usable force: its stamp is 5.000 s ahead of the '
     'robot state (the two clocks disagree?)'),
])
def test_waiting_says_what_it_waits_for(inputs, message):
    """Issue 21 item 7: the diagnostics said 'waiting for force and robot state' while both
    arrived (a force on another clock, or too old): the message names what is missing."""
    m = SafetyController()
    for what in inputs:
        if what == 'force':
            m.on_force(1.0, T0)
        elif what == 'old force':
            m.on_force(1.0, T0 - 2_000 * MS)
        elif what == 'ahead force':
            m.on_force(1.0, T0 + 5_000 * MS)
        else:
            m.step(T0, CONTACT)
    assert m.mode == WAITING and m.health() == ('WARN', message)


def test_a_brief_velocity_spike_is_no_runaway():
    """A touch-down or a burst of late states moves the filtered velocity above the limit for
    a few ms: no retract; held above it for velocity_limit_time it is one."""
    m, k = _control()
    z = CONTACT[2]
    for i in range(400):
        z += (0.3 if 100 <= i < 110 else 0.0) * 1e-3          # 10 ms at 0.3 m/s
        m.on_force(3.0, T0 + k * MS)
        m.step(T0 + k * MS, [0.0, 0.0, z])
        k += 1
    assert m.mode == CONTROL and m.velocity_trips == 0
    assert m.config.velocity_limit_time == 0.02


def _descent(gap, carrier_z, force=0.0, force_command=3.0, periods=1500):
    """Force control in the air at z = 5 mm, then a path down to the surface (z = 0) and 10 mm
    along x, followed for ``periods`` with the carrier held at ``carrier_z`` [m] (a descent that
    held steps or the drive's hold slowed down) and ``force`` [N] fresh at every period."""
    m = SafetyController(ControllerConfig(force_command=force_command, approach_gap=gap))
    top = np.array([0.0, 0.0, 0.005])
    for k in range(10):
        m.on_force(0.0, T0 + k * MS)
        m.step(T0 + k * MS, top)
    m.on_path([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]])
    for k in range(10, 10 + periods):
        m.on_force(force, T0 + k * MS)
        m.step(T0 + k * MS, [0.0, 0.0, carrier_z])
    assert m.mode == CONTROL
    return m


def test_the_path_waits_for_a_tool_that_is_still_on_its_way_down():
    """1.5 s at 5 mm/s: the descent (5 mm, 1 s) and 2.5 mm along the stroke. A carrier still
    3 mm above the surface with no contact force keeps the path at the setpoint it could not
    follow (0.5 mm below it); approach_gap 0 goes on along the stroke (the busy-PC run whose
    tool touched down 7.8 mm along its first stroke)."""
    waits = _descent(0.0005, 0.003)
    assert waits.position_command[0] == 0.0
    assert waits.setpoint[2] == pytest.approx(0.0025, abs=1e-5)
    assert waits.approach_steps == pytest.approx(1500 - 500, abs=2)
    assert waits.health() == ('OK', 'force control')         # waiting 1 s: a slow descent
    goes_on = _descent(0.0, 0.003)
    assert goes_on.position_command[0] == pytest.approx(0.0025, abs=1e-5)
    assert goes_on.approach_steps == 0


@pytest.mark.parametrize('carrier_z, force, force_command', [
    (0.0, 0.0, 3.0),            # the carrier follows its setpoint down: nothing to wait for
    (0.003, 2.0, 3.0),          # pressing (above the expected surface): grinding, not approaching
    (0.003, 0.0, 0.0),          # no force command: a position move in the air
])
def test_the_path_does_not_wait_when_the_tool_arrived_presses_or_is_not_pressing(
        carrier_z, force, force_command):
    m = _descent(0.0005, carrier_z, force, force_command)
    assert m.approach_steps == 0
    assert m.position_command[0] == pytest.approx(0.0025, abs=1e-5)


def test_the_path_resumes_when_the_tool_comes_down():
    """The carrier reaches the surface: the path goes on from where it waited (the last
    2.5 mm down in 0.5 s, then along the stroke), no step lost or skipped."""
    m = _descent(0.0005, 0.003)
    waited = m.approach_steps
    k = 1510
    for _ in range(700):
        m.on_force(0.0, T0 + k * MS)
        m.step(T0 + k * MS, [0.0, 0.0, 0.0])
        k += 1
    assert m.approach_steps == waited
    assert m.setpoint[2] == pytest.approx(0.0, abs=1e-9)
    assert m.position_command[0] == pytest.approx(0.001, abs=1e-5)


def test_a_tool_that_does_not_come_down_is_a_warning_after_two_seconds():
    """A carrier that cannot come down (kept 3 mm up for 3.5 s) holds the path for ever: the
    diagnostics say so after 2 s of waiting, with how far up and how hard it presses; a
    carrier that arrives clears it."""
    m = _descent(0.0005, 0.003, periods=2490)
    assert m.health() == ('OK', 'force control')                # 1.99 s of waiting
    m = _descent(0.0005, 0.003, periods=3500)
    assert m.health() == ('WARN', 'force control, the path has waited 3.0 s for the tool: the '
                          'carrier is 0.5 mm above its setpoint, pressing 0.00 N '
                          '(approach_gap 0.5 mm)')
    m.on_force(0.0, T0 + 3510 * MS)
    m.step(T0 + 3510 * MS, [0.0, 0.0, 0.0])
    assert m.health() == ('OK', 'force control')
