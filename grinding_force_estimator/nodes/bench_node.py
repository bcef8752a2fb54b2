"""``gfe bench node``: 1 kHz WrenchStamped through the force_estimator node vs a bare relay.

Three processes per run: a publisher process sends ``--rate`` Hz WrenchStamped (reliable)
for 1 s of warm-up (not timed) plus ``--duration`` s on ``/ft_sensor/wrench``; the node under
test (the force_estimator node, or a bare rclpy relay node that republishes every message
unchanged: ``relay`` with message objects and ``rclpy.spin`` as a typical Python filter node,
``raw_relay`` with raw bytes on the package's executor, for information) publishes
``/ft_sensor/wrench_filtered``; this process receives. The send time (CLOCK_MONOTONIC [ns],
shared by all processes on the machine) travels in ``wrench.torque.z``, which the estimator
passes through unchanged (run with ``passthrough:=raw``; the default low-passes it); header
stamps are a regular 1 ms sequence so the estimator's input guard sees a clean stream.
Measured per run: lost messages, publish-to-receive latency p50/p99/max [ms], CPU time of the
node process per message [us]
(/proc/<pid>/stat utime+stime over the run). Targets: estimator p99 <= 1.5x relay p99, CPU per
message <= 0.5x relay's (:data:`CPU_TARGET`).

The estimator also reports, from its own ``/diagnostics`` during the timed part, its compute
time per message (``compute p50 [us]``: decoding, ``EstimatorPipeline.step``, publishing the
output and its validity, bookkeeping) beside the time of ``EstimatorPipeline.step`` alone in
the same callbacks (``pipeline step p50 [us]``): the node's overhead around the pipeline, both
measured in one run under the same load (information: with the fused model's step at about
10-40 us, the two rmw publishes alone are several times the step, so the ratio that an
earlier target bounded at 2x no longer says how thin the adapter is; CPU per message beside
the relay does). For information the
step is also timed back to back in this process on the same samples (a hot loop: caches warm,
no DDS in between, so it reads lower than the step inside a 1 kHz callback). Plus the node's
resident memory at the end of the run and its start-up time (process start to its output
publisher being discovered).

Also runnable as ``python -m grinding_force_estimator.nodes.bench_node {relay,publish}`` (the
two helper processes).
"""

import argparse
import math
import os
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from grinding_force_estimator.estimator.model_file import save_model

#: The nodes measured, in this order: the targets' baseline, the cheapest relay, the estimator.
KINDS = ('relay', 'raw_relay', 'estimator')
HELP = '1 kHz WrenchStamped through force_estimator vs a bare relay node'
TOPIC_IN = '/ft_sensor/wrench'
TOPIC_OUT = '/ft_sensor/wrench_filtered'
TOPIC_VALIDITY = '/force_estimator/validity'
DEPTH = 2000
#: Target: the estimator's CPU per message at most this times the relay's, in the same run.
CPU_TARGET = 0.5


def add_arguments(parser):
    parser.add_argument('--duration', type=float, default=60.0,
                        help='seconds of 1 kHz traffic per run (default 60)')
    parser.add_argument('--rate', type=float, default=1000.0, help='messages/s (default 1000)')
    parser.add_argument('--model', default=None,
                        help='model file (default: the shipped one, else an untrained TDNN)')
    parser.add_argument('--validity', action='store_true',
                        help="also subscribe the estimator's ~/validity (a consumer of both "
                        'outputs; counted)')
    parser.add_argument('--thread-priority', type=int, default=0, metavar='P',
                        help="the estimator's thread_priority (SCHED_FIFO 1-99; default 0: "
                        'normal scheduling, preempted by the other processes)')
    parser.add_argument('--nodes', nargs='+', choices=KINDS, default=list(KINDS),
                        help='the nodes to run (default all; the ratios need relay and '
                        'estimator)')


# ----- helper processes ----------------------------------------------------------------------
def _qos():
    from rclpy.qos import QoSProfile
    return QoSProfile(depth=DEPTH)


def relay_main(raw=False):
    """A bare relay node. ``raw=False`` (the targets' baseline): what a typical rclpy filter
    node does, message objects and ``rclpy.spin``. ``raw=True`` (for information): raw bytes
    in and out on the executor of the package's nodes (``nodes._common.make_executor``), the
    cheapest node rclpy allows, so its ratio is what the estimator's own work costs."""
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import ExternalShutdownException
    from grinding_force_estimator.nodes._common import make_executor
    rclpy.init()
    node = rclpy.create_node('bench_relay')
    pub = node.create_publisher(WrenchStamped, TOPIC_OUT, _qos())
    node.create_subscription(WrenchStamped, TOPIC_IN, pub.publish, _qos(), raw=raw)
    try:
        if raw:
            executor = make_executor(node.context)
            executor.add_node(node)
            while node.context.ok():
                executor.spin_once(timeout_sec=0.1)
        else:
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def publish_main(duration, rate, warmup=1.0):
    """Publish ``(warmup + duration) * rate`` messages at ``rate``; print the count sent.

    The first ``warmup`` s carry send time 0 (excluded from the latency statistics): they
    cover DDS's first reliable repairs after matching and the estimator's 511-sample warm-up.
    """
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.duration import Duration
    rclpy.init()
    node = rclpy.create_node('bench_publisher')
    pub = node.create_publisher(WrenchStamped, TOPIC_IN, _qos())
    deadline = time.monotonic() + 120
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    n_warm = int(round(warmup * rate))
    n = n_warm + int(round(duration * rate))
    period = int(round(1e9 / rate))
    msg = WrenchStamped()
    msg.header.frame_id = 'ft_sensor'
    f, t = msg.wrench.force, msg.wrench.torque
    start = time.monotonic_ns() + 50_000_000
    for i in range(n):
        due = start + i * period
        now = time.monotonic_ns()
        if due > now:
            time.sleep((due - now) / 1e9)
        stamp = 1_000_000_000 + i * 1_000_000
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        x = i * 1e-3
        f.z = 20.0 + 5.0 * np.sin(0.8 * x) + 0.8 * np.sin(2 * np.pi * 250 * x)
        t.z = float(time.monotonic_ns()) if i >= n_warm else 0.0
        pub.publish(msg)
    pub.wait_for_all_acked(Duration(seconds=30))
    print(n, flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


# ----- the benchmark -------------------------------------------------------------------------
def _cpu_s(pid):
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _stop(proc):
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


def _run_one(kind, model_path, duration, rate, session):
    py = sys.executable
    if kind in ('relay', 'raw_relay'):
        cmd = [py, '-m', 'grinding_force_estimator.nodes.bench_node', 'relay'] + \
            (['--raw'] if kind == 'raw_relay' else [])
    else:
        cmd = [py, '-m', 'grinding_force_estimator.nodes.force_estimator', '--ros-args',
               '-p', f'model_path:={model_path}', '-p', 'input_reliability:=reliable',
               '-p', f'input_depth:={DEPTH}', '-p', f'output_depth:={DEPTH}',
               '-p', f'thread_priority:={session["thread_priority"]}',
               '-p', 'passthrough:=raw']      # torque.z carries the send time
    t_start = time.monotonic()
    node = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    recv_t, sent_t = session['recv'], session['sent']
    recv_t.clear()
    sent_t.clear()
    session['diag'].clear()
    session['validity'].clear()
    pub = None
    try:
        sub = session['sub']
        deadline = time.monotonic() + 120
        while sub.get_publisher_count() == 0 and time.monotonic() < deadline:
            if node.poll() is not None:
                raise RuntimeError(f'{kind} node exited: {node.stderr.read().decode()[-2000:]}')
            time.sleep(0.05)
        startup_s = time.monotonic() - t_start
        time.sleep(0.5)
        cpu0 = _cpu_s(node.pid)
        pub = subprocess.Popen([py, '-m', 'grinding_force_estimator.nodes.bench_node',
                                'publish', '--duration', str(duration), '--rate', str(rate)],
                               stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        out, _ = pub.communicate(timeout=duration * 3 + 120)
        sent = int(out.strip().splitlines()[-1])
        deadline = time.monotonic() + 30
        while len(recv_t) < sent and time.monotonic() < deadline:
            time.sleep(0.05)
        cpu1 = _cpu_s(node.pid)
        rss_mb = _rss_mb(node.pid)
    finally:
        if pub is not None:
            _stop(pub)
        _stop(node)
    recv = np.array(recv_t, dtype=np.float64)
    send = np.array(sent_t, dtype=np.float64)
    n = len(recv)
    timed = send > 0                      # the warm-up second carries send time 0
    lat_ms = (recv[timed] - send[timed]) / 1e6
    out = {'sent': sent, 'received': n, 'lost': sent - n,
           'latency_p50_ms': float(np.percentile(lat_ms, 50)) if lat_ms.size else math.nan,
           'latency_p99_ms': float(np.percentile(lat_ms, 99)) if lat_ms.size else math.nan,
           'latency_max_ms': float(lat_ms.max()) if lat_ms.size else math.nan,
           'cpu_us_per_msg': (cpu1 - cpu0) / max(n, 1) * 1e6, 'rss_mb': rss_mb,
           'startup_s': startup_s}
    if kind == 'estimator':
        out.update(_compute_times(session['diag'], rate))
        out['validity_received'] = len(session['validity'])
    return out


def _rss_mb(pid):
    """Resident memory of process ``pid`` [MiB] (VmRSS of /proc/<pid>/status)."""
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024
    return math.nan


def _compute_times(statuses, rate):
    """The estimator's per-period compute and step p50 [us] from its /diagnostics (the periods
    with traffic: input rate above half ``rate``), their medians and the ratio."""
    compute, step = [], []
    for kv in statuses:
        try:
            if float(kv.get('input rate [Hz]', 'nan')) > 0.5 * rate:
                c, s = float(kv['compute p50 [us]']), float(kv['pipeline step p50 [us]'])
            else:
                continue
        except (KeyError, ValueError):
            continue
        if math.isfinite(c) and math.isfinite(s):
            compute.append(c)
            step.append(s)
    c50 = float(np.median(compute)) if compute else math.nan
    s50 = float(np.median(step)) if step else math.nan
    return {'compute_p50_us': c50, 'step_p50_us': s50, 'compute_periods': len(compute),
            'compute_over_step': c50 / s50 if s50 > 0 else math.nan}


def hot_step_p50_us(model_path, n=3000):
    """``EstimatorPipeline.step`` p50 [us] back to back in this process, on the samples the
    publisher sends (for information: warm caches, no callbacks in between)."""
    from grinding_force_estimator.estimator.model_file import load_model
    from grinding_force_estimator.estimator.pipeline import EstimatorPipeline
    pipe = EstimatorPipeline(load_model(model_path))
    times = []
    for i in range(n):
        x = i * 1e-3
        v = (0.0, 0.0, 20.0 + 5.0 * math.sin(0.8 * x) + 0.8 * math.sin(2 * math.pi * 250 * x),
             0.0, 0.0, 0.0)
        t0 = time.perf_counter_ns()
        pipe.step(1_000_000_000 + i * 1_000_000, 'ft_sensor', v, t0)
        times.append(time.perf_counter_ns() - t0)
    return float(np.percentile(times[600:], 50)) / 1e3


def benchmark_model(model_path=None):
    """The model file a node benchmark runs: ``model_path``, else the shipped model, else an
    untrained CNN+MS TDNN (the same compute cost) in a temporary directory.

    Returns ``(path, tmpdir or None, note)``; keep ``tmpdir`` alive while the node runs.
    """
    from grinding_force_estimator.estimator.model_file import shipped_model_path
    from grinding_force_estimator.training.network import build_estimator
    if model_path is not None:
        return str(model_path), None, ''
    shipped = shipped_model_path()
    if shipped.is_file():
        return str(shipped), None, ''
    tmp = tempfile.TemporaryDirectory()
    path = str(Path(tmp.name) / 'cnn_ms_untrained.npz')
    save_model(path, build_estimator('cnn_ms', seed=0))
    return path, tmp, 'shipped model absent: an untrained cnn_ms TDNN (same compute cost)'


def run(args):
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import SingleThreadedExecutor
    model_path, tmp, note = benchmark_model(args.model)
    recv, sent = [], []

    def on_msg(raw):      # raw CDR: torque.z is the last 8 bytes (little-endian double)
        recv.append(time.monotonic_ns())
        sent.append(struct.unpack_from('<d', raw, len(raw) - 8)[0])

    diag = []

    def on_diag(arr):
        for st in arr.status:
            if st.name.endswith(': force estimation'):
                diag.append({kv.key: kv.value for kv in st.values})

    rclpy.init()
    node = rclpy.create_node('bench_receiver')
    sub = node.create_subscription(WrenchStamped, TOPIC_OUT, on_msg, _qos(), raw=True)
    from diagnostic_msgs.msg import DiagnosticArray
    from grinding_force_estimator.nodes._common import diagnostics_qos
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, diagnostics_qos())
    validity = []
    if getattr(args, 'validity', False):
        node.create_subscription(DiagnosticArray, TOPIC_VALIDITY, validity.append, _qos(),
                                 raw=True)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.05)
    th = threading.Thread(target=spin, daemon=True)
    th.start()
    session = {'sub': sub, 'recv': recv, 'sent': sent, 'diag': diag, 'validity': validity,
               'thread_priority': getattr(args, 'thread_priority', 0)}
    results = {}
    kinds = [k for k in KINDS if k in args.nodes]
    try:
        for kind in kinds:
            print(f'bench node: {kind}, {args.duration:g} s at {args.rate:g} Hz ...',
                  file=sys.stderr, flush=True)
            results[kind] = _run_one(kind, model_path, args.duration, args.rate, session)
    finally:
        stop.set()
        th.join(timeout=5)
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        if tmp is not None:
            tmp.cleanup()
    results.update({'duration_s': args.duration, 'rate_hz': args.rate, 'model': model_path,
                    'note': note, 'validity_subscribed': bool(getattr(args, 'validity', False)),
                    'thread_priority': getattr(args, 'thread_priority', 0)})
    print(f"{'node':<10} {'sent':>7} {'lost':>6} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} "
          f"{'CPU us/msg':>11} {'RSS MiB':>8} {'start s':>8}")
    for kind in kinds:
        x = results[kind]
        print(f"{kind:<10} {x['sent']:>7} {x['lost']:>6} {x['latency_p50_ms']:>8.3f} "
              f"{x['latency_p99_ms']:>8.3f} {x['latency_max_ms']:>8.3f} "
              f"{x['cpu_us_per_msg']:>11.1f} {x['rss_mb']:>8.1f} {x['startup_s']:>8.2f}")
    results['no_loss'] = all(results[k]['lost'] == 0 for k in kinds)
    if 'relay' in results and 'estimator' in results:
        r, e = results['relay'], results['estimator']
        p99_ratio = e['latency_p99_ms'] / r['latency_p99_ms']
        cpu_ratio = e['cpu_us_per_msg'] / r['cpu_us_per_msg']
        results.update({'p99_ratio': p99_ratio, 'cpu_ratio': cpu_ratio,
                        'p99_target_ok': bool(p99_ratio <= 1.5),
                        'cpu_target_ok': bool(cpu_ratio <= CPU_TARGET)})
        print(f'estimator/relay: p99 latency {p99_ratio:.2f}x (target <= 1.5x: '
              f"{'met' if results['p99_target_ok'] else 'NOT met'}), CPU per message "
              f"{cpu_ratio:.2f}x (target <= {CPU_TARGET:g}x: "
              f"{'met' if results['cpu_target_ok'] else 'NOT met'})")
    if 'raw_relay' in results and 'estimator' in results:
        raw, e = results['raw_relay'], results['estimator']
        results['p99_ratio_raw_relay'] = e['latency_p99_ms'] / raw['latency_p99_ms']
        results['cpu_ratio_raw_relay'] = e['cpu_us_per_msg'] / raw['cpu_us_per_msg']
        print(f"estimator/raw_relay (information): p99 latency "
              f"{results['p99_ratio_raw_relay']:.2f}x, CPU per message "
              f"{results['cpu_ratio_raw_relay']:.2f}x")
    if 'estimator' in results:
        e = results['estimator']
        e['hot_step_p50_us'] = hot_step_p50_us(model_path)
        e['around_step_p50_us'] = e['compute_p50_us'] - e['step_p50_us']
        print(f"estimator compute p50 {e['compute_p50_us']:.1f} us = EstimatorPipeline.step "
              f"p50 {e['step_p50_us']:.1f} us in the same callbacks + "
              f"{e['around_step_p50_us']:.1f} us around it (decoding, the two publishes; "
              f"{e['compute_periods']} diagnostics periods; information: "
              f"{e['compute_over_step']:.2f}x); step back to back in this process: "
              f"{e['hot_step_p50_us']:.1f} us")
    results['ok'] = bool(results['no_loss'])
    if note:
        print(f'note: {note}')
    return results


def _main(argv=None):
    p = argparse.ArgumentParser(prog='python -m grinding_force_estimator.nodes.bench_node')
    sub = p.add_subparsers(dest='role', required=True)
    sub.add_parser('relay').add_argument('--raw', action='store_true')
    pp = sub.add_parser('publish')
    pp.add_argument('--duration', type=float, default=60.0)
    pp.add_argument('--rate', type=float, default=1000.0)
    a = p.parse_args(argv)
    if a.role == 'relay':
        return relay_main(raw=a.raw)
    return publish_main(a.duration, a.rate)


if __name__ == '__main__':
    sys.exit(_main())
