"""Closed loop on one PC: fake_ft_sensor (simulated robot + F/T) -> force_estimator ->
impedance_controller -> back to the simulator.

    ros2 launch grinding_force_estimator grinding.launch.py [force_source:=raw]
        [model_path:=/path/model.pt] [use_sim:=false] [lockstep:=true]
        [invalid_output:=fallback|estimate|none]

With ``use_sim:=false`` the simulator is not started: a real F/T driver publishes
``/ft_sensor/wrench`` and the robot publishes ``/carrier/state`` / takes
``/carrier/force_command`` (remap to your driver's topics here).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'grinding_force_estimator'


def generate_launch_description():
    config = os.path.join(get_package_share_directory(PACKAGE), 'config')
    model_path = LaunchConfiguration('model_path')
    force_source = LaunchConfiguration('force_source')
    return LaunchDescription([
        DeclareLaunchArgument('model_path', default_value='',
                              description="model file; '' = the shipped cnn_ms.pt"),
        DeclareLaunchArgument('force_source', default_value='estimate',
                              description='controller force input: estimate | raw'),
        DeclareLaunchArgument('use_sim', default_value='true',
                              description='start fake_ft_sensor (the simulated grinder)'),
        DeclareLaunchArgument('lockstep', default_value='false',
                              description='simulator waits for each step\'s command'),
        DeclareLaunchArgument('invalid_output', default_value='fallback',
                              description='estimator output when invalid: fallback | '
                              'estimate | none'),
        Node(package=PACKAGE, executable='fake_ft_sensor', name='fake_ft_sensor',
             parameters=[os.path.join(config, 'fake_ft_sensor.yaml'),
                         {'lockstep': LaunchConfiguration('lockstep')}],
             condition=IfCondition(LaunchConfiguration('use_sim')), output='screen'),
        Node(package=PACKAGE, executable='force_estimator', name='force_estimator',
             parameters=[os.path.join(config, 'force_estimator.yaml'),
                         {'model_path': model_path,
                          'invalid_output': LaunchConfiguration('invalid_output')}],
             output='screen'),
        Node(package=PACKAGE, executable='impedance_controller', name='impedance_controller',
             parameters=[os.path.join(config, 'impedance_controller.yaml'),
                         {'force_source': force_source}], output='screen'),
    ])
