"""The nodes' own settings and their parameter files (pure Python: the YAML, the docs and the
tests read them without rclpy).

* force_estimator: :class:`EstimatorNodeSettings` + the estimator's
  :class:`~grinding_force_estimator.estimator.pipeline.PipelineConfig`.
* impedance_controller: :class:`~grinding_force_estimator.control.config.ControllerConfig` +
  :class:`ControllerNodeSettings`.
* fake_ft_sensor: :class:`FakeSensorSettings`.

Each node declares its parameters from these dataclasses
(:func:`~grinding_force_estimator.nodes._common.declare_settings`), and its file in
``config/`` is generated from the same fields under the key ``'/**'`` (any node name, any
namespace)::

    python -m grinding_force_estimator.nodes.settings --write config
"""

import argparse
import dataclasses
import sys
import textwrap
from pathlib import Path

from grinding_force_estimator import settings
from grinding_force_estimator.settings import setting


def _thread_priority(what):
    return setting(
        0, f'SCHED_FIFO priority of {what}, 0-99 (0: normal scheduling). Like ros2_control\'s '
        'thread_priority (50); needs an rtprio limit or CAP_SYS_NICE, else the node warns and '
        'runs normally', low=0, high=99, read_only=True, cli=False)


@dataclasses.dataclass(frozen=True)
class EstimatorNodeSettings:
    """Parameters of the node around the pipeline: model, QoS, diagnostics, scheduling."""

    model_path: str = setting(
        '', 'Model file (gfe train output); empty = the shipped fused estimator '
        '(share/grinding_force_estimator/models/fused.npz)', read_only=True, cli=False)
    diagnostics_period: float = setting(
        1.0, 'Period of the /diagnostics status [s]', low=0.05, high=60.0, read_only=True,
        cli=False)
    input_reliability: str = setting(
        'best_effort', 'Input QoS reliability: best_effort (SensorDataQoS, REP 2003: accepts '
        'reliable and best-effort publishers) or reliable (lossless bag replay)',
        choices=('best_effort', 'reliable'), read_only=True, cli=False)
    input_depth: int = setting(50, 'Input queue depth [messages]', low=1, high=100000,
                               read_only=True, cli=False)
    output_depth: int = setting(100, 'Output queue depth [messages]', low=1, high=100000,
                                read_only=True, cli=False)
    thread_priority: int = _thread_priority("the node's input thread (the 1 kHz wait-set loop)")
    input_cpu: int = setting(
        -1, 'CPU the input thread runs on (e.g. one kept free with isolcpus); -1: any. Not '
        'permitted or no such CPU: the node warns and runs unpinned', low=-1, high=1023,
        read_only=True, cli=False)

    def __post_init__(self):
        settings.validate(self)


@dataclasses.dataclass(frozen=True)
class ControllerNodeSettings:
    """The impedance_controller's parameter beside :class:`ControllerConfig`: scheduling."""

    thread_priority: int = _thread_priority("the node's executor thread")

    def __post_init__(self):
        settings.validate(self)


def _ro(default, description, **kw):
    return setting(default, description, read_only=True, cli=False, **kw)


@dataclasses.dataclass(frozen=True)
class FakeSensorSettings:
    """The fake_ft_sensor node's parameters: the simulated grinder and F/T sensor."""

    seed: int = _ro(0, 'Seed of the simulator and the sensor model', low=0, high=2 ** 31 - 1)
    randomise: bool = _ro(False, 'Randomise the grinder (friction, motor, unbalance) and the '
                          'sensor draws from the seed')
    sensor_errors: bool = _ro(True, 'Apply the F/T error model (hysteresis, creep, drift, '
                              'noise, ...) to the wrist')
    offset_n: float = setting(0.0, 'Offset added to the wrist force.z from offset_at_s on [N]',
                              low=-1000.0, high=1000.0, cli=False)
    offset_at_s: float = setting(0.0, 'Simulated time the offset appears [s]', low=0.0,
                                 high=1e6, cli=False)
    drift_rate_n_per_s: float = _ro(0.0, 'Linear drift of the wrist force.z [N/s]',
                                    low=-100.0, high=100.0)
    tare_weight_n: float = _ro(0.0, 'Weight present at tare (reads low by it afterwards) [N]',
                               low=-1000.0, high=1000.0)
    tare_at_s: float = _ro(0.2, 'Automatic tare in air at this simulated time [s] (< 0.016: '
                           'none)', low=0.0, high=1e6)
    command_timeout: float = setting(0.05, 'Lockstep: the longest wait for the command of a '
                                     'state [s]', low=0.001, high=10.0, cli=False)
    max_command_delay: float = _ro(
        0.003, 'A force command stamped more than this before the current state (simulated '
        'time) is not applied: the drive holds its position itself until one arrives in time '
        '[s]', low=0.0, high=10.0)
    max_catch_up: float = _ro(0.05, 'Behind by more than this, stop catching up (skip wall '
                              'time) [s]', low=0.002, high=10.0)
    hold_until_command: bool = _ro(True, 'Hold the carrier against gravity (brakes) until the '
                                   'first force command arrives; false = drives off, it drops '
                                   'onto the table')
    lockstep: bool = _ro(False, 'After publishing a state, wait (at most command_timeout) for '
                         'the force command stamped with it before the next step: the loop '
                         'delay is one step whatever the host load; slower than real time '
                         'when the loop is slow')
    publish_spindle: bool = _ro(True, 'Publish ~/spindle_hz')
    publish_depth: int = _ro(100, 'Queue depth of the published topics [messages]', low=1,
                             high=100000)
    diagnostics_period: float = _ro(1.0, 'Period of /diagnostics [s]', low=0.05, high=60.0)
    thread_priority: int = _thread_priority('the 1 kHz simulation thread and of the executor '
                                            'thread (they share the GIL)')

    def __post_init__(self):
        settings.validate(self)


_REGENERATE = 'python -m grinding_force_estimator.nodes.settings --write config'


def _header(node, what, classes):
    text = (f"{node} node parameters: {what} (docs/ros.md). The key '/**' applies them to the "
            'node under any name and in any namespace (ros2 run ... --ros-args -r __ns:=/cell1 '
            f'-r __node:=other_name --params-file this.yaml). Generated from {classes}; a '
            'default is changed there, then regenerated:')
    return textwrap.fill(text, 97, break_on_hyphens=False) + '\n' + _REGENERATE


def _files():
    """``{node name: (groups, header)}`` of the three parameter files, in ``config/``."""
    from grinding_force_estimator.control.config import ControllerConfig
    from grinding_force_estimator.estimator.pipeline import PipelineConfig
    return {
        'force_estimator': ((EstimatorNodeSettings(), PipelineConfig()), _header(
            'force_estimator', 'the estimator',
            'pipeline.PipelineConfig and nodes.settings.EstimatorNodeSettings')),
        'impedance_controller': ((ControllerConfig(), ControllerNodeSettings()), _header(
            'impedance_controller', "the paper's gains (x, y, z slides)",
            'control.config.ControllerConfig and nodes.settings.ControllerNodeSettings')),
        'fake_ft_sensor': ((FakeSensorSettings(),), _header(
            'fake_ft_sensor', 'the simulated grinder + F/T sensor',
            'nodes.settings.FakeSensorSettings')),
    }


#: The nodes with a parameter file ``config/<name>.yaml``.
NODES = ('force_estimator', 'impedance_controller', 'fake_ft_sensor')


def node_yaml(node):
    """The commented parameter file ``config/<node>.yaml`` of ``node`` (one of
    :data:`NODES`)."""
    groups, header = _files()[node]
    return settings.yaml_text(groups, header=header)


def node_groups(node):
    """The settings dataclass instances (defaults) whose fields are ``node``'s parameters."""
    return _files()[node][0]


def node_table(node):
    """``node``'s parameters as the Markdown table of docs/ros.md."""
    return settings.markdown_table(node_groups(node))


def estimator_yaml():
    """The commented parameter file of the force_estimator node (config/force_estimator.yaml)."""
    return node_yaml('force_estimator')


def main(argv=None):
    p = argparse.ArgumentParser(prog='python -m grinding_force_estimator.nodes.settings',
                                description='Print or write the nodes\' parameter files.')
    p.add_argument('node', nargs='?', default='force_estimator', choices=NODES,
                   help='print this node\'s file (default force_estimator)')
    p.add_argument('--write', metavar='DIR', help='write all of them to DIR/<node>.yaml')
    p.add_argument('--table', action='store_true',
                   help="print the node's parameters as docs/ros.md's Markdown table")
    a = p.parse_args(argv)
    if a.write:
        from grinding_force_estimator.io.atomic import write_text
        for node in NODES:
            write_text(Path(a.write) / f'{node}.yaml', node_yaml(node))
        return 0
    sys.stdout.write(node_table(a.node) if a.table else node_yaml(a.node))
    return 0


if __name__ == '__main__':
    sys.exit(main())
