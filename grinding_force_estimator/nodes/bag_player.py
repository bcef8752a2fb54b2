"""``gfe replay BAG --publish``: a bag's WrenchStamped topics published over ROS at their
recorded pace, a chunk at a time (a stand-in for ``ros2 bag play``, which this machine
lacks)."""

import sys
import time

import numpy as np

from grinding_force_estimator.errors import BagError, ConfigError
from grinding_force_estimator.io import bags
from grinding_force_estimator.io.topics import WRIST


def publish_bag(bag, rate=1.0, topics=None, reliable=True, depth=1000, wait_subscribers=0.0,
                node_name='gfe_replay', log=sys.stderr):
    """Publish a bag's WrenchStamped topics over ROS at ``rate`` x the recorded pace.

    The bag is read a chunk at a time (bounded memory, any length) and every message is
    published as the CDR payload it was recorded with, in log-time order. ``topics``: the
    topics to publish (default every WrenchStamped topic); ``wait_subscribers`` [s]: wait up to
    this long for a subscriber on the wrist topic (else on any) first. Returns the number of
    messages published. Stand-in for ``ros2 bag play``.
    """
    if not (rate > 0):
        raise ConfigError(f'rate={rate!r}: must be > 0')
    with bags.open_bag(bag) as reader:
        names = [t for t in (topics or reader.wrench_topics()) if t in reader.wrench_topics()]
        if not any(reader.counts.get(t) for t in names):
            raise BagError(f'{str(bag)!r} has no wrench messages to publish')
        return _publish(reader, names, rate, reliable, depth, wait_subscribers, node_name, log)


def _publish(reader, names, rate, reliable, depth, wait_subscribers, node_name, log):
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    own = not rclpy.ok()
    if own:
        rclpy.init()
    node = rclpy.create_node(node_name)
    try:
        qos = QoSProfile(depth=depth)
        if not reliable:
            qos.reliability = ReliabilityPolicy.BEST_EFFORT
        pubs = {t: node.create_publisher(WrenchStamped, t, qos) for t in names}
        waited = [pubs[WRIST]] if WRIST in pubs else list(pubs.values())
        deadline = time.monotonic() + wait_subscribers
        while time.monotonic() < deadline and \
                all(p.get_subscription_count() == 0 for p in waited):
            time.sleep(0.05)
        t_bag0 = t_wall0 = None
        sent = 0
        for chunk in reader.chunks(names):
            parts = [(c.log_ns, np.full(len(c), k), c.payloads.as_list())
                     for k, c in enumerate(chunk.values())]
            times = np.concatenate([p[0] for p in parts])
            which = np.concatenate([p[1] for p in parts])
            order = np.argsort(times, kind='stable')
            publishers = [pubs[c.topic] for c in chunk.values()]
            payloads = [p[2] for p in parts]
            offsets = np.cumsum([0] + [len(p[0]) for p in parts])
            if t_bag0 is None:
                t_bag0, t_wall0 = int(times[order[0]]), time.monotonic_ns()
            for i in order.tolist():
                k = int(which[i])
                delay = t_wall0 + int((int(times[i]) - t_bag0) / rate) - time.monotonic_ns()
                if delay > 200_000:
                    time.sleep(delay / 1e9)
                publishers[k].publish(bytes(payloads[k][i - offsets[k]]))
                sent += 1
        if reliable:   # let subscribers acknowledge before the writers go away
            from rclpy.duration import Duration
            for p in pubs.values():
                p.wait_for_all_acked(Duration(seconds=30))
        print(f'published {sent} messages on {sorted(pubs)}', file=log)
        return sent
    finally:
        node.destroy_node()
        if own:
            rclpy.try_shutdown()
