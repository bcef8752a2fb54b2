"""Test-suite set-up shared by every test module.

DDS isolation: before anything imports rclpy, every test run gets its own ROS_DOMAIN_ID and
discovery limited to this host, so parallel runs never see each other's nodes.
"""

import os
import random

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(1, 101)))
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
os.environ.setdefault('MPLBACKEND', 'Agg')
