"""One simulated run of the grinder under the impedance controller: the one episode loop.

Every simulated trial, the demo's offline loop and the in-air recordings run this way:

1. the carrier starts at rest with its weight held (no free fall): one physics step with the
   controller's hold force, and the controller is reset at that position;
2. :meth:`Episode.step` once per millisecond: the wrist sensor is tared at ``tare_step`` (in
   the air, before that step's physics), the physics advances under the controller's last
   command, and the controller computes the next command from the new sample, the position
   command, the force command and the force it is fed back (the order of a robot's control
   loop: the command of step k acts during step k + 1).

What differs between the callers - the command schedule, the force fed back (the true contact
force low-passed, the wrist sensor, the estimator), what is recorded - stays with them.
"""

from grinding_force_estimator.control import ImpedanceController, ImpedanceGains
from grinding_force_estimator.errors import SimulationError


class Episode:
    """The loop of the module docstring around ``sim`` (a :class:`GrindingSim`).

    ``gains``: :class:`ImpedanceGains` (default the paper's); ``tare_step``: the step whose
    start tares the wrist sensor (None: never); ``in_air``: raise :class:`SimulationError` if
    the tool touches the workpiece (``what`` names the caller in the message).
    """

    #: The reference force above which an in-air episode has touched the workpiece [N].
    TOUCH_N = 0.01

    def __init__(self, sim, gains=None, tare_step=None, in_air=False, what='episode'):
        self.sim = sim
        self.controller = ImpedanceController(gains or ImpedanceGains())
        self.tare_step = tare_step
        self.in_air = in_air
        self.what = what
        self.command = sim.hold_force()
        sample = sim.step(self.command)
        self.controller.reset(sample.position, self.command)
        #: the position at rest before the first step [m] ``[shape=(3,)]``
        self.start = sample.position.copy()
        #: the last sample (the rest sample before the first step)
        self.last = sample
        #: steps run so far
        self.k = 0

    def step(self, position_command, force_command=0.0, force=0.0):
        """One millisecond; returns the new :class:`SimSample`.

        ``position_command`` [m] ``[shape=(3,)]``, ``force_command`` [N]; ``force``: the force
        fed back to the controller [N], or a function of the new sample returning it.
        """
        if self.k == self.tare_step:
            self.sim.tare()
        sample = self.sim.step(self.command)
        if self.in_air and sample.reference[2] > self.TOUCH_N:
            raise SimulationError(f'{self.what}: the tool touched the workpiece at step '
                                  f'{self.k} ({sample.reference[2]:.3f} N)')
        f = force(sample) if callable(force) else force
        self.command = self.controller.update(sample.position, f, position_command,
                                              force_command)
        self.last = sample
        self.k += 1
        return sample

