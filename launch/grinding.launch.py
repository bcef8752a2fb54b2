"""The closed loop in simulation on one PC: fake_ft_sensor (the simulated grinder, robot and
F/T sensor) -> force_estimator -> impedance_controller -> back to the simulator.

    ros2 launch grinding_force_estimator grinding.launch.py [namespace:=sim1]
        [force_source:=raw] [model_path:=/path/model.npz] [lockstep:=true]

Simulation only: the impedance controller needs the simulator's ``carrier/state`` and drives
its ``carrier/force_command``. For a real cell start the estimator alone
(``force_estimator.launch.py``). The estimator is that launch file, included with its default
parameter file.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, GroupAction, IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution, ThisLaunchFileDir
from launch_ros.actions import Node, PushRosNamespace
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

PACKAGE = 'grinding_force_estimator'


def _config(name):
    return PathJoinSubstitution([FindPackageShare(PACKAGE), 'config', name])


def generate_launch_description():
    arg = LaunchConfiguration
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the three nodes'),
        DeclareLaunchArgument('model_path', default_value='',
                              description="model file; '' = the shipped fused estimator"),
        DeclareLaunchArgument('force_source', default_value='estimate',
                              description='controller force input: estimate | raw'),
        DeclareLaunchArgument('lockstep', default_value='false',
                              description="simulator waits for each step's command"),
        GroupAction([
            PushRosNamespace(arg('namespace')),
            Node(package=PACKAGE, executable='fake_ft_sensor', name='fake_ft_sensor',
                 parameters=[_config('fake_ft_sensor.yaml'),
                             {'lockstep': ParameterValue(arg('lockstep'), value_type=bool)}],
                 output='screen'),
            IncludeLaunchDescription(
                PythonLaunchDescriptionSource(
                    PathJoinSubstitution([ThisLaunchFileDir(), 'force_estimator.launch.py'])),
                launch_arguments={'model_path': arg('model_path')}.items()),
            Node(package=PACKAGE, executable='impedance_controller',
                 name='impedance_controller',
                 parameters=[_config('impedance_controller.yaml'),
                             {'force_source': ParameterValue(arg('force_source'),
                                                             value_type=str)}],
                 output='screen'),
        ]),
    ])
