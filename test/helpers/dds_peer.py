"""A stand-alone DDS peer for the two-host test: a 1 kHz wrench publisher plus a receiver.

Run as ``python test/helpers/dds_peer.py --count N``; publishes ``/ft_sensor/wrench``
(reliable, as REP 2003 asks of sensor drivers) at 1 kHz after the estimator has matched,
counts the ``/ft_sensor/wrench_filtered`` messages that come back and prints one JSON line.
"""

import argparse
import json
import threading
import time


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument('--count', type=int, default=3000)
    parser.add_argument('--rate', type=float, default=1000.0)
    parser.add_argument('--match-timeout', type=float, default=30.0)
    args = parser.parse_args()

    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    rclpy.init()
    node = rclpy.create_node('dds_peer')
    pub = node.create_publisher(WrenchStamped, '/ft_sensor/wrench',
                                QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    received = []

    def on_filtered(msg):
        received.append((msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
                         time.monotonic_ns()))

    node.create_subscription(WrenchStamped, '/ft_sensor/wrench_filtered', on_filtered,
                             QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()

    deadline = time.monotonic() + args.match_timeout
    while (pub.get_subscription_count() == 0 or
           node.count_publishers('/ft_sensor/wrench_filtered') == 0):
        if time.monotonic() > deadline:
            print(json.dumps({'error': 'estimator not discovered'}), flush=True)
            return 3
        time.sleep(0.05)
    time.sleep(1.0)  # let the reverse direction match too

    msg = WrenchStamped()
    msg.header.frame_id = 'ft_sensor'
    period = 1.0 / args.rate
    t0 = time.monotonic()
    import math
    for i in range(args.count):
        target = t0 + i * period
        while True:
            now = time.monotonic()
            if now >= target:
                break
            if target - now > 0.0005:
                time.sleep(target - now - 0.0003)
        stamp = 1_000_000_000 + i * 1_000_000
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        msg.wrench.force.z = 3.0 + 0.8 * math.sin(2 * math.pi * 220.0 * i / args.rate)
        pub.publish(msg)
    send_s = time.monotonic() - t0
    settle = time.monotonic() + 5.0
    while len(received) < args.count and time.monotonic() < settle:
        time.sleep(0.05)
    executor.shutdown(timeout_sec=1.0)
    stamps = sorted(s for s, _ in received)
    arrival = [r for _, r in received]
    span_s = (max(arrival) - min(arrival)) / 1e9 if len(arrival) > 1 else 0.0
    print(json.dumps({'sent': args.count, 'received': len(received),
                      'unique': len(set(stamps)), 'send_s': send_s,
                      'receive_rate_hz': (len(arrival) - 1) / span_s if span_s else 0.0}),
          flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
