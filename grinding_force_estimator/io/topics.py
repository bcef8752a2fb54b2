"""The topic names and frames of the package, once.

Absolute names are the defaults of the bag tools (``gfe replay``, ``train``, ``evaluate``,
``dataset``: ``--wrench-topic``/``--reference-topic`` override them). The nodes use the same
names relative (:func:`relative`), so that ``-r`` remapping and namespaces apply.
"""

#: The wrist F/T sensor (geometry_msgs/WrenchStamped, with its errors).
WRIST = '/ft_sensor/wrench'
#: The reference sensor under the workpiece (simulator / calibration rig).
REFERENCE = '/worktable/wrench'
#: The estimator's output (the wrist wrench with force.z replaced by the estimate).
FILTERED = '/ft_sensor/wrench_filtered'
#: One JSON std_msgs/String per simulated trial bag.
METADATA = '/trial/metadata'

FRAME_WRIST = 'ft_sensor'
FRAME_REFERENCE = 'worktable'

WRENCH_TYPE = 'geometry_msgs/msg/WrenchStamped'
STRING_TYPE = 'std_msgs/msg/String'


def relative(topic):
    """``'/ft_sensor/wrench'`` -> ``'ft_sensor/wrench'`` (a node's remappable name)."""
    return topic.lstrip('/')
