"""The controller, pure numpy (no rclpy): impedance law, safety state machine, path follower.

* :mod:`.impedance` - :class:`ImpedanceGains`, :class:`ImpedanceController` (impedance law +
  disturbance observer, one call per control period).
* :mod:`.path` - :class:`PathFollower` (a polyline at a constant speed).
* :mod:`.safety` - :class:`ControllerConfig` (every parameter of the ``impedance_controller``
  node, with default, range and description) and :class:`SafetyController`, the node's whole
  logic as a state machine stepped with integer-nanosecond stamps.
"""

from grinding_force_estimator.control.config import ControllerConfig
from grinding_force_estimator.control.impedance import ImpedanceController, ImpedanceGains
from grinding_force_estimator.control.path import PathFollower
from grinding_force_estimator.control.safety import SafetyController

__all__ = ['ControllerConfig', 'ImpedanceController', 'ImpedanceGains', 'PathFollower',
           'SafetyController']
