"""``gfe replay BAG --publish``: a bag's WrenchStamped topics published over ROS at their
recorded pace (a stand-in for ``ros2 bag play``, which this machine lacks)."""

import sys
import time

import numpy as np

from grinding_force_estimator.errors import BagError, ConfigError
from grinding_force_estimator.io import bags
from grinding_force_estimator.io.topics import WRIST


def bag_messages(data, topics=None):
    """All wrench samples of ``data`` (a ``BagData``) merged in log-time order.

    Returns a list of ``(time_ns, topic, stamp_ns, values (6,), frame_id)``; ``time_ns`` is the
    log time when the bag has it, else the header stamp.
    """
    events = []
    for topic, s in data.series.items():
        if topics is not None and topic not in topics:
            continue
        if not hasattr(s, 'stamps_ns') or not hasattr(s, 'values'):
            continue
        stamps = np.asarray(s.stamps_ns, dtype=np.int64)
        log = stamps if getattr(s, 'log_ns', None) is None else np.asarray(s.log_ns, np.int64)
        for t, st, v in zip(log.tolist(), stamps.tolist(), np.asarray(s.values)):
            events.append((t, topic, st, v, s.frame_id))
    events.sort(key=lambda e: e[0])
    return events


def publish_bag(bag, rate=1.0, topics=None, reliable=True, depth=1000, wait_subscribers=0.0,
                node_name='gfe_replay', log=sys.stderr):
    """Publish a bag's WrenchStamped topics over ROS at ``rate`` x the recorded pace.

    ``wait_subscribers`` [s]: wait up to this long for a subscriber on every topic first.
    Returns the number of messages published. Stand-in for ``ros2 bag play``.
    """
    if not (rate > 0):
        raise ConfigError(f'rate={rate!r}: must be > 0')
    data = bags.read_bag(bag, require=())
    events = bag_messages(data, topics)
    if not events:
        raise BagError(f'{str(bag)!r} has no wrench messages to publish')
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from grinding_force_estimator.io.cdr import encode_wrench
    own = not rclpy.ok()
    if own:
        rclpy.init()
    node = rclpy.create_node(node_name)
    try:
        qos = QoSProfile(depth=depth)
        if not reliable:
            qos.reliability = ReliabilityPolicy.BEST_EFFORT
        pubs = {t: node.create_publisher(WrenchStamped, t, qos)
                for t in sorted({e[1] for e in events})}
        # Wait for a subscriber on the wrist topic (the estimator's input), else on any.
        waited = [pubs[WRIST]] if WRIST in pubs else list(pubs.values())
        deadline = time.monotonic() + wait_subscribers
        while time.monotonic() < deadline and \
                all(p.get_subscription_count() == 0 for p in waited):
            time.sleep(0.05)
        t_bag0 = events[0][0]
        t_wall0 = time.monotonic_ns()
        for i, (t, topic, stamp_ns, v, frame) in enumerate(events):
            due = t_wall0 + int((t - t_bag0) / rate)
            delay = due - time.monotonic_ns()
            if delay > 200_000:
                time.sleep(delay / 1e9)
            # raw CDR (cdr.encode_wrench): no rclpy message conversion per sample
            pubs[topic].publish(encode_wrench(stamp_ns, frame, v.tolist()))
        if reliable:   # let subscribers acknowledge before the writers go away
            from rclpy.duration import Duration
            for p in pubs.values():
                p.wait_for_all_acked(Duration(seconds=30))
        print(f'published {len(events)} messages on {sorted(pubs)}', file=log)
        return len(events)
    finally:
        node.destroy_node()
        if own:
            rclpy.try_shutdown()
