"""Loop delay (issue 21 item 12): the laws against a delayed loop, the robot's own hold of late
commands. Pure: no rclpy, no DDS, no sleeps.

The plant is the nominal carrier: masses ``ImpedanceGains().inertia`` [kg] per axis, gravity
on z, 1 ms steps; the actuator force reaches it ``delay`` steps after it was computed (the
loop through the middleware on a busy PC).
"""

import collections

import numpy as np
import pytest

from grinding_force_estimator.control import ImpedanceController, ImpedanceGains
from grinding_force_estimator.control.config import ControllerConfig
from grinding_force_estimator.control.drive import DriveHold
from grinding_force_estimator.control.impedance import GRAVITY, HoldLaw
from grinding_force_estimator.control.safety import HOLD, RETRACT, SafetyController
from grinding_force_estimator.errors import ConfigError

MS = 1_000_000
M = np.array(ImpedanceGains().inertia)
WEIGHT = np.array([0.0, 0.0, M[2] * GRAVITY])


class Carrier:
    """The nominal carrier (semi-implicit Euler, 1 ms) with the force applied ``delay`` steps
    late; starts at rest at ``p0`` [m], the weight applied until the first command lands."""

    def __init__(self, p0, delay):
        self.p = np.array(p0, dtype=float)
        self.v = np.zeros(3)
        self.queue = collections.deque([WEIGHT.copy()] * delay)

    def step(self, u):
        self.queue.append(np.array(u, dtype=float))
        f = self.queue.popleft()
        self.v += (f - WEIGHT) / M * 1e-3
        self.p += self.v * 1e-3
        return self.p.copy()


def _hold_run(law_update, delay, n=3000):
    """``n`` steps of a position hold 5 mm above the start with ``delay`` steps of loop delay;
    returns (final error [m], largest |velocity| [m/s], largest |position| [m])."""
    c = Carrier([0.0, 0.0, 0.0], delay)
    target = np.array([0.0, 0.0, 0.005])
    p = c.p.copy()
    vmax = pmax = 0.0
    for _ in range(n):
        p = c.step(law_update(p, target))
        vmax, pmax = max(vmax, np.abs(c.v).max()), max(pmax, np.abs(p).max())
        if pmax > 1.0:
            break
    return float(np.abs(p - target).max()), vmax, pmax


@pytest.mark.parametrize('delay', [1, 30])
def test_the_hold_law_holds_through_tens_of_ms_of_loop_delay(delay):
    """HoldLaw at its default bandwidth: 5 mm up and held within 0.2 mm, slower than
    0.05 m/s, with 1 ms and with 30 ms of loop delay."""
    law = HoldLaw()
    law.reset(np.zeros(3))
    err, vmax, _ = _hold_run(law.update, delay)
    assert err < 2e-4 and vmax < 0.05


def test_the_impedance_law_runs_away_with_30_ms_of_loop_delay():
    """The reason for the hold law: the impedance law (30 Hz DOB, Kd_z 120 N s/m) holding
    position only, with the same 30 ms of delay, leaves the 5 mm target by more than 10 cm
    (with 1 ms it holds within 0.2 mm)."""
    for delay, bad in ((1, False), (30, True)):
        law = ImpedanceController()
        law.reset(np.zeros(3), WEIGHT)
        err, vmax, pmax = _hold_run(lambda p, t: law.update(p, 0.0, t, 0.0), delay)
        assert (pmax > 0.1) == bad and (err < 2e-4) != bad


def test_hold_law_gains_and_bad_bandwidth():
    law = HoldLaw(bandwidth_rad_s=4.0)
    assert law.kd == pytest.approx(M * 9.0) and law.kp == pytest.approx(M * 24.0)
    assert law.ki == pytest.approx(M * 16.0)
    law.reset(np.zeros(3))
    assert law.update(np.zeros(3), np.zeros(3)) == pytest.approx(WEIGHT)
    for bad in (0.0, -1.0, float('nan'), True):
        with pytest.raises(ConfigError, match='bandwidth_rad_s'):
            HoldLaw(bandwidth_rad_s=bad)


def test_the_first_command_carries_the_weight():
    """The controller's first command holds the carrier's nominal weight (the simulator's
    brakes let go on it): before, the law started at 0 N and the carrier dropped on every
    start-up, tripping the velocity limit on a busy host; here it stays within 0.1 mm for
    300 ms of waiting, with 20 ms of loop delay."""
    m = SafetyController(ControllerConfig())
    c = Carrier([0.0, 0.0, 0.01], 20)
    p = c.p.copy()
    first = None
    for k in range(300):
        u = m.step(k * MS, p).force
        first = u if first is None else first
        p = c.step(u)
    assert first == pytest.approx(WEIGHT)
    assert abs(p[2] - 0.01) < 1e-4 and m.mode == 'waiting'


def test_a_retract_with_loop_delay_stays_calm():
    """A force-limit retract in contact, then 2 s with 30 ms of loop delay: the retract and
    the hold (the hold law) rise 5 mm and stay there within 0.5 mm, never faster than
    0.06 m/s (before: the same 1 kHz law as in control, which ran away)."""
    m = SafetyController(ControllerConfig(force_command=3.0))
    c = Carrier([0.0, 0.0, 0.0], 30)
    p = c.p.copy()
    vmax = 0.0
    for k in range(2000):
        m.on_force(40.0 if k < 100 else 0.0, k * MS)
        p = c.step(m.step(k * MS, p).force)
        if k > 100:
            vmax = max(vmax, np.abs(c.v).max())
    assert m.mode == HOLD and m.last_retract_reason == 'force limit'
    assert abs(p[2] - 0.005) < 5e-4 and vmax < 0.06
    assert RETRACT != m.mode


def test_the_drive_applies_commands_in_time_and_holds_through_late_ones():
    """DriveHold: a command stamped within max_delay_ns of the state is applied as sent; a
    later one is not: the carrier is held where it was with the mean applied command fed
    forward (here the weight + 1 N of pressing: the command continues), while the late
    commands would have pushed 20 N up; an in-time command applies again."""
    d = DriveHold(3 * MS)
    c = Carrier([0.0, 0.0, 0.0], 0)
    press = WEIGHT - [0.0, 0.0, 1.0]
    for k in range(50):
        assert np.array_equal(d.apply(k * MS, c.p, press, (k - 3) * MS), press)
    c.v[:] = 0.0
    c.p[:] = 0.0
    late = WEIGHT + [0.0, 0.0, 20.0]
    first = None
    for k in range(50, 550):
        u = d.apply(k * MS, c.p, late, (k - 4) * MS)
        first = u if first is None else first
        c.queue.append(u)
        c.queue.popleft()
        f = u + [0.0, 0.0, 1.0]     # the contact pushes back 1 N
        c.v += (f - WEIGHT) / M * 1e-3
        c.p += c.v * 1e-3
    assert first == pytest.approx(press)
    assert d.holding and d.holds == 1 and d.held_steps == 500
    assert np.abs(c.p).max() < 1e-4
    assert np.array_equal(d.apply(600 * MS, c.p, late, 599 * MS), late) and not d.holding
    assert d.apply(601 * MS, c.p, None, 0) is not None and d.holds == 2


def test_drive_refuses_a_bad_delay():
    for bad in (-1, 0.5, True, None):
        with pytest.raises(ConfigError, match='max_delay_ns'):
            DriveHold(bad)
