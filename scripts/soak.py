#!/usr/bin/env python3
"""Soak test (not in CI): N minutes of 1 kHz WrenchStamped through the force_estimator node.

Processes: the force_estimator node (``input_reliability:=reliable``, depth 2000), a
publisher process (``python -m grinding_force_estimator.nodes.bench_node publish``: 1 s
untimed warm-up, then the run; header stamps a clean 1 ms sequence, send time CLOCK_MONOTONIC
in ``torque.z``, which the node passes through), and this process receiving
``ft_sensor/wrench_filtered``. Reported (JSON, ``--json``; a summary on stderr):

* lost messages = sent - received (target 0),
* publish-to-receive latency p50/p99/max per bucket (``--bucket`` s, default 60) [ms],
* the node's RSS (/proc/<pid>/status VmRSS) every second; growth = last - the value
  ``--settle`` s after the start of the timed traffic (target < 5 MB).

Usage: ``.venv/bin/python scripts/soak.py --minutes 10 --json results/soak.json``.
Needs the DDS isolation of the tests when run next to other people's nodes: set
``ROS_DOMAIN_ID`` (a private one) and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.
"""

import argparse
import json
import math
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

DEPTH = 2000


def rss_kb(pid):
    """VmRSS of ``pid`` [kB] (None when the process is gone)."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _stop(proc):
    """terminate, wait, kill - by PID only."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


def _percentiles(lat_ms):
    import numpy as np
    if lat_ms.size == 0:
        return {'n': 0, 'p50_ms': None, 'p99_ms': None, 'max_ms': None}
    return {'n': int(lat_ms.size), 'p50_ms': float(np.percentile(lat_ms, 50)),
            'p99_ms': float(np.percentile(lat_ms, 99)), 'max_ms': float(lat_ms.max())}


def run_soak(duration_s, model_path=None, rate=1000.0, bucket_s=60.0, settle_s=10.0,
             log=sys.stderr):
    """Run the soak; returns the result dict (see the module docstring)."""
    import numpy as np
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile
    from grinding_force_estimator.nodes.bench_node import benchmark_model
    model_path, tmp, _ = benchmark_model(model_path)
    py = sys.executable
    recv, sent_t = [], []

    def on_msg(raw):       # raw CDR: torque.z = the last 8 bytes (little-endian double)
        recv.append(time.monotonic_ns())
        sent_t.append(struct.unpack_from('<d', raw, len(raw) - 8)[0])

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('soak_receiver', context=ctx)
    sub = node.create_subscription(WrenchStamped, 'ft_sensor/wrench_filtered', on_msg,
                                   QoSProfile(depth=DEPTH), raw=True)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.05)
    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    est = subprocess.Popen(
        [py, '-m', 'grinding_force_estimator.nodes.force_estimator', '--ros-args',
         '-p', f'model_path:={model_path}', '-p', 'input_reliability:=reliable',
         '-p', f'input_depth:={DEPTH}', '-p', f'output_depth:={DEPTH}'],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    pub = None
    rss = []
    try:
        deadline = time.monotonic() + 120
        while sub.get_publisher_count() == 0 and time.monotonic() < deadline:
            if est.poll() is not None:
                raise RuntimeError(f'force_estimator exited: {est.stderr.read().decode()[-2000:]}')
            time.sleep(0.05)
        time.sleep(0.5)
        pub = subprocess.Popen([py, '-m', 'grinding_force_estimator.nodes.bench_node',
                                'publish', '--duration', str(duration_s), '--rate', str(rate)],
                               stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                               start_new_session=True)
        t0 = time.monotonic()
        next_report = t0 + bucket_s
        while pub.poll() is None:
            rss.append((time.monotonic() - t0, rss_kb(est.pid)))
            if time.monotonic() >= next_report:
                print(f'[soak] {time.monotonic() - t0:.0f} s: received {len(recv)}, '
                      f'RSS {rss[-1][1] / 1024:.1f} MB', file=log, flush=True)
                next_report += bucket_s
            if time.monotonic() - t0 > duration_s * 3 + 120:
                raise RuntimeError('publisher did not finish')
            time.sleep(1.0)
        out = pub.stdout.read()
        sent = int(out.strip().splitlines()[-1])
        deadline = time.monotonic() + 30
        while len(recv) < sent and time.monotonic() < deadline:
            time.sleep(0.05)
        rss.append((time.monotonic() - t0, rss_kb(est.pid)))
        alive = est.poll() is None
    finally:
        if pub is not None:
            _stop(pub)
        _stop(est)
        stop.set()
        spinner.join(timeout=5)
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        if tmp is not None:
            tmp.cleanup()
    r = np.array(recv, dtype=np.float64)
    s = np.array(sent_t, dtype=np.float64)
    timed = s > 0                              # the publisher's warm-up second carries 0
    lat = (r[timed] - s[timed]) / 1e6
    t_rel = (s[timed] - s[timed].min()) / 1e9 if timed.any() else s[timed]
    buckets = []
    for k in range(max(1, int(math.ceil(duration_s / bucket_s)))):
        m = (t_rel >= k * bucket_s) & (t_rel < (k + 1) * bucket_s)
        buckets.append({'start_s': k * bucket_s, **_percentiles(lat[m])})
    rss_t = [t for t, v in rss if v is not None]
    rss_v = [v for t, v in rss if v is not None]
    base_i = next((i for i, t in enumerate(rss_t) if t >= settle_s), 0)
    growth_mb = (rss_v[-1] - rss_v[base_i]) / 1024 if rss_v else None
    return {'duration_s': duration_s, 'rate_hz': rate, 'model': str(model_path),
            'sent': sent, 'received': len(recv), 'lost': sent - len(recv),
            'node_alive_at_end': alive, 'latency_overall': _percentiles(lat),
            'latency_per_bucket': buckets, 'bucket_s': bucket_s,
            'rss_mb': {'start': rss_v[0] / 1024 if rss_v else None,
                       'after_settle': rss_v[base_i] / 1024 if rss_v else None,
                       'end': rss_v[-1] / 1024 if rss_v else None,
                       'max': max(rss_v) / 1024 if rss_v else None,
                       'settle_s': settle_s, 'growth_after_settle': growth_mb},
            'rss_samples': [[round(t, 1), v] for t, v in rss]}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--minutes', type=float, default=10.0)
    p.add_argument('--rate', type=float, default=1000.0)
    p.add_argument('--model', default=None, help='model file (default: shipped, else untrained)')
    p.add_argument('--bucket', type=float, default=60.0, help='latency bucket [s]')
    p.add_argument('--settle', type=float, default=10.0,
                   help='RSS baseline this long after the start [s]')
    p.add_argument('--json', default=None, help='write the result here')
    a = p.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    res = run_soak(a.minutes * 60.0, a.model, a.rate, a.bucket, a.settle)
    text = json.dumps(res, indent=1)
    if a.json:
        out = Path(a.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(f'.{out.name}.tmp-{os.getpid()}')
        tmp.write_text(text + '\n')
        os.replace(tmp, out)
    summary = {k: res[k] for k in ('sent', 'received', 'lost', 'node_alive_at_end')}
    print(json.dumps({**summary, 'p99_ms_per_bucket': [b['p99_ms'] for b in
                                                       res['latency_per_bucket']],
                      'rss_growth_mb': res['rss_mb']['growth_after_settle']}), file=sys.stderr)
    return 0 if res['lost'] == 0 else 1


if __name__ == '__main__':
    sys.exit(main())
