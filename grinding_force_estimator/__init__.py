"""grinding_force_estimator: drift-free contact-force estimation for grinding robots.

Estimates the contact force Fz from the vibration frequency in a wrist force/torque signal
(Nogi, Sakaino, Tsuji, "Force control of grinding process based on frequency analysis").
The core (features, models, training, control law, simulator) is plain numpy/torch/MuJoCo and
never imports rclpy; the ROS 2 nodes in :mod:`grinding_force_estimator.nodes` are thin adapters.
"""

__version__ = '0.1.0'
