"""The robot's own side of an actuator-force command stream: a late command is not applied.

Pure numpy, no rclpy, no clock of its own. The ``fake_ft_sensor`` node (the simulated robot)
calls :meth:`DriveHold.apply` once per 1 ms step, inside its simulation thread, with the newest
command it received and the stamp of the robot state that command answers.

An external force command is part of a feedback loop through the middleware: a command
computed for the state at ``t - d`` and applied at ``t`` is a loop delay ``d``. The impedance
law (30 Hz disturbance observer, ``Kd_z = 120 N s/m``) is unstable from a few ms of such delay
(measured in the closed loop: an oscillating contact force from 5 ms, a runaway in air at
10 ms). A real robot's drive does not apply a command that arrives too late for its cycle; it
keeps its own servo in charge (a 1 kHz position hold, no middleware in that loop), as the
stream of a robot that stops getting commands in time. So here:

* a command whose stamp is at most ``max_delay_ns`` before the current state's is applied as
  sent (and remembered: the mean of the last ``FEED_FORWARD_STEPS`` applied commands);
* a later one (or none) is replaced by the drive's hold: :class:`HoldLaw` at
  ``bandwidth_rad_s`` (no delay in this loop, so it can be stiff) around the position where
  the commands went late, with the mean applied command as the feed-forward (the weight and,
  in contact, the pressing force: the contact force stays as it was instead of jumping);
* the next command in time is applied again.

Counters: ``held_steps`` (steps on the drive's hold) and ``holds`` (times it took over).
"""

import collections

import numpy as np

from grinding_force_estimator.control.impedance import HoldLaw, ImpedanceGains
from grinding_force_estimator.errors import ConfigError

#: Applied commands averaged for the hold's feed-forward (1 ms steps: the last 20 ms).
FEED_FORWARD_STEPS = 20
#: Bandwidth of the drive's own hold [rad/s]: stiff, its loop has no delay.
DRIVE_BANDWIDTH_RAD_S = 40.0


class DriveHold:
    """See the module docstring. ``max_delay_ns``: the latest a command may be [ns] (its
    stamp before the current state's); ``gains``: the carrier's masses (``inertia``), filter
    and period of the hold law (:class:`ImpedanceGains`)."""

    def __init__(self, max_delay_ns, gains: ImpedanceGains = ImpedanceGains(),
                 bandwidth_rad_s=DRIVE_BANDWIDTH_RAD_S):
        if isinstance(max_delay_ns, bool) or not isinstance(max_delay_ns, (int, np.integer)) \
                or max_delay_ns < 0:
            raise ConfigError(f'max_delay_ns must be an integer >= 0, got {max_delay_ns!r}')
        self.max_delay_ns = int(max_delay_ns)
        self.law = HoldLaw(gains, bandwidth_rad_s)
        self._recent = collections.deque(maxlen=FEED_FORWARD_STEPS)
        self._sum = np.zeros(3)
        self.holding = False
        self.hold_position = None
        self.held_steps = self.holds = 0

    def apply(self, stamp_ns, position, command, command_stamp_ns):
        """The actuator force [N] (3,) to apply in the step after the state ``stamp_ns`` [ns]
        at ``position`` [m] (3,): ``command`` [N] (3,) if ``command_stamp_ns`` (the stamp of the
        state it answers) is at most ``max_delay_ns`` before ``stamp_ns``, else the hold's."""
        late = command is None or stamp_ns - command_stamp_ns > self.max_delay_ns
        if not late:
            u = np.array(command, dtype=float)
            if self.holding:
                self.holding = False
            if len(self._recent) == self._recent.maxlen:
                self._sum -= self._recent[0]
            self._recent.append(u)
            self._sum += u
            return u
        if not self.holding:
            self.holding = True
            self.holds += 1
            self.hold_position = np.array(position, dtype=float)
            ff = self._sum / len(self._recent) if self._recent else None
            self.law.reset(self.hold_position, ff)
        self.held_steps += 1
        return self.law.update(position, self.hold_position)
