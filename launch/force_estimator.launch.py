"""The force estimator alone, for a real cell: your F/T driver in, the estimate out.

    ros2 launch grinding_force_estimator force_estimator.launch.py
        [namespace:=cell1] [input_topic:=/netft/wrench] [output_topic:=ft_sensor/wrench_filtered]
        [params_file:=/path/my_force_estimator.yaml] [model_path:=/path/model.npz]
        [use_sim_time:=false]

Starts one node, force_estimator, and nothing else. ``input_topic`` and ``output_topic`` are
remappings of the node's ``ft_sensor/wrench`` and ``ft_sensor/wrench_filtered`` (relative
names resolve under ``namespace``; give an absolute name for a driver outside it).
``params_file`` defaults to the installed ``config/force_estimator.yaml`` (keyed ``'/**'``, so
it applies under any namespace). ``model_path`` and ``use_sim_time`` given here override the
parameter file; left empty (the default) they are not passed at all, so the file's values hold
(its ``model_path``, else '' = the shipped fused estimator; its ``use_sim_time``, else false).
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

PACKAGE = 'grinding_force_estimator'


def _estimator(context):
    """The node, with ``model_path`` / ``use_sim_time`` after the parameter file only when
    given (later parameters override earlier ones: an empty default would replace the file's
    value)."""
    arg = LaunchConfiguration
    overrides = {}
    if arg('model_path').perform(context):
        overrides['model_path'] = ParameterValue(arg('model_path'), value_type=str)
    if arg('use_sim_time').perform(context):
        overrides['use_sim_time'] = ParameterValue(arg('use_sim_time'), value_type=bool)
    return [Node(package=PACKAGE, executable='force_estimator', name='force_estimator',
                 namespace=arg('namespace'),
                 parameters=[arg('params_file')] + ([overrides] if overrides else []),
                 remappings=[('ft_sensor/wrench', arg('input_topic')),
                             ('ft_sensor/wrench_filtered', arg('output_topic'))],
                 output='screen')]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the node, e.g. cell1'),
        DeclareLaunchArgument('input_topic', default_value='ft_sensor/wrench',
                              description='the F/T driver topic (geometry_msgs/WrenchStamped)'),
        DeclareLaunchArgument('output_topic', default_value='ft_sensor/wrench_filtered',
                              description='the estimate (geometry_msgs/WrenchStamped)'),
        DeclareLaunchArgument(
            'params_file',
            default_value=PathJoinSubstitution([FindPackageShare(PACKAGE), 'config',
                                                'force_estimator.yaml']),
            description='parameter file (default: the installed config/force_estimator.yaml)'),
        DeclareLaunchArgument('model_path', default_value='',
                              description="model file, overrides the parameter file's; '' = "
                              "the file's (shipped file: '' = the shipped fused estimator)"),
        DeclareLaunchArgument('use_sim_time', default_value='',
                              description='use /clock (simulation or bag replay) for the '
                              "node's timers: true | false; '' = the parameter file's, else "
                              'false'),
        OpaqueFunction(function=_estimator),
    ])
