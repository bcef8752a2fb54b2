"""The force_estimator node's own settings (pure Python: the YAML and the tests read them
without rclpy). The estimator's settings are :class:`~grinding_force_estimator.pipeline
.PipelineConfig`; the node declares both (:func:`~grinding_force_estimator.nodes._common
.declare_settings`)."""

import dataclasses

from grinding_force_estimator import settings
from grinding_force_estimator.settings import setting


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
    thread_priority: int = setting(
        0, "SCHED_FIFO priority of the node's executor thread, 0-99 (0: normal scheduling). "
        "Like ros2_control's thread_priority (50); needs an rtprio limit or CAP_SYS_NICE, else "
        'the node warns and runs normally', low=0, high=99, read_only=True, cli=False)

    def __post_init__(self):
        settings.validate(self)


YAML_HEADER = """force_estimator node parameters (docs/ros.md). The key '/**' applies them to
the node under any name and in any namespace (ros2 run ... --ros-args -r __ns:=/cell1 -r
__node:=fe_left --params-file this.yaml). Generated from the settings dataclasses
(grinding_force_estimator.pipeline.PipelineConfig, nodes.settings.EstimatorNodeSettings):
python -m grinding_force_estimator.nodes.settings > config/force_estimator.yaml"""


def estimator_yaml():
    """The commented parameter file of the force_estimator node (config/force_estimator.yaml)."""
    from grinding_force_estimator.pipeline import PipelineConfig
    return settings.yaml_text((EstimatorNodeSettings(), PipelineConfig()), header=YAML_HEADER)


if __name__ == '__main__':
    print(estimator_yaml(), end='')
