"""Two hosts: sensor publisher and estimator in two network namespaces joined by a veth pair.

The paper ran the estimation on a second PC. Here each "PC" is a network namespace with its own
loopback and one end of a veth pair (addresses of our own test hosts only), Fast DDS is limited
to UDPv4 (no shared memory, so the traffic really crosses the veth link) and discovery uses the
subnet's multicast. Needs root and ``ip netns``; skipped with the reason otherwise.
"""

import json
import os
import random
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from grinding_force_estimator.training.network import build_estimator
from grinding_force_estimator.estimator.model_file import save_model

pytestmark = [pytest.mark.ros, pytest.mark.slow]

ROOT = Path(__file__).resolve().parent.parent


def _ip(*args, check=True):
    return subprocess.run(['ip', *args], capture_output=True, text=True, check=check)


@pytest.fixture
def two_hosts():
    if os.geteuid() != 0 or shutil.which('ip') is None:
        pytest.skip('needs root and iproute2 to create network namespaces')
    tag = f'{os.getpid() % 10000}'
    ns_a, ns_b = f'gfe_sensor_{tag}', f'gfe_estim_{tag}'
    va, vb = f'gfa{tag}', f'gfb{tag}'
    probe = _ip('netns', 'add', ns_a, check=False)
    if probe.returncode != 0:
        pytest.skip(f'network namespaces not permitted here: {probe.stderr.strip()}')
    subnet = random.randint(0, 250)
    addr_a, addr_b = f'10.231.{subnet}.1', f'10.231.{subnet}.2'
    try:
        _ip('netns', 'add', ns_b)
        _ip('link', 'add', va, 'type', 'veth', 'peer', 'name', vb)
        _ip('link', 'set', va, 'netns', ns_a)
        _ip('link', 'set', vb, 'netns', ns_b)
        for ns, dev, addr in ((ns_a, va, addr_a), (ns_b, vb, addr_b)):
            _ip('-n', ns, 'addr', 'add', f'{addr}/24', 'dev', dev)
            _ip('-n', ns, 'link', 'set', dev, 'up', 'multicast', 'on')
            _ip('-n', ns, 'link', 'set', 'lo', 'up')
            _ip('-n', ns, 'route', 'add', '224.0.0.0/4', 'dev', dev)
        yield ns_a, ns_b, addr_a, addr_b
    finally:
        _ip('netns', 'del', ns_a, check=False)
        _ip('netns', 'del', ns_b, check=False)


def test_estimates_cross_hosts_at_1khz_without_loss(two_hosts, tmp_path):
    ns_a, ns_b, addr_a, addr_b = two_hosts
    model = save_model(tmp_path / 'm.npz', build_estimator('cnn_ms', seed=0))
    env = dict(os.environ)
    env.update({'ROS_DOMAIN_ID': str(random.randint(1, 101)),
                'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET',
                'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4',
                'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp',
                'PYTHONPATH': str(ROOT)})
    env.pop('ROS_STATIC_PEERS', None)
    estimator = subprocess.Popen(
        ['ip', 'netns', 'exec', ns_b, sys.executable, '-m',
         'grinding_force_estimator.nodes.force_estimator', '--ros-args',
         '-p', f'model_path:={model}', '-p', 'warmup:=lowpass',
         '-p', 'input_reliability:=reliable',
         # lossless set-up as in the soak and replay: queues that ride through a 2 s stall of
         # either process on a loaded host (the default 50 overflowed under a CPU hog)
         '-p', 'input_depth:=2000', '-p', 'output_depth:=2000'],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        time.sleep(2.0)
        assert estimator.poll() is None, estimator.stdout.read()
        count = 3000
        peer = subprocess.run(
            ['ip', 'netns', 'exec', ns_a, sys.executable,
             str(ROOT / 'test' / 'helpers' / 'dds_peer.py'), '--count', str(count)],
            env=env, capture_output=True, text=True, timeout=120, cwd=ROOT)
        lines = [ln for ln in peer.stdout.splitlines() if ln.startswith('{')]
        assert lines, f'peer printed nothing: {peer.stdout}\n{peer.stderr}'
        result = json.loads(lines[-1])
        assert 'error' not in result, result
        assert result['received'] == count, result
        assert result['unique'] == count, result
        # the link carried 1 kHz: the sender kept pace and the answers arrived at that rate
        assert result['send_s'] < count / 1000.0 * 1.2, result
        assert result['receive_rate_hz'] > 800.0, result
    finally:
        estimator.terminate()
        try:
            estimator.wait(timeout=10)
        except subprocess.TimeoutExpired:
            estimator.kill()
            estimator.wait()
