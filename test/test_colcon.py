"""The README's robot-PC commands, run as written in a fresh colcon workspace.

README.md's "On a robot PC" block: ``mkdir -p ~/ws/src && cd ~/ws/src && git clone ...``
(here: the package's files copied, as a clone would give them), then ``cd ~/ws && colcon
build --packages-select grinding_force_estimator``, ``source install/setup.bash`` (with bash)
and ``ros2 run grinding_force_estimator force_estimator ...``, each run by bash literally with
``HOME`` set to a temporary directory, so ``~/ws`` is a fresh workspace. One build per module,
shared by the tests.

``ros2`` (ros2cli) is not installable from PyPI here: a bash function stands in for ``ros2
run`` and does what it does, finding the package's prefix with ament_index_python on the
sourced ``AMENT_PREFIX_PATH`` and executing ``<prefix>/lib/<package>/<executable> ARGS``.
``ros2 launch`` lines are not run (test/test_launch.py tests the launch files), nor is
``rosdep install`` (it needs the rosdistro index from the network): its dependency types are
checked here and its keys by test/test_package_xml.py.

The installed executable then starts, with the README's parameter file and with no
parameters at all, loads the shipped fused model from the install space (its log and
/diagnostics say so) and publishes: a DDS subscriber here receives its estimates.
"""

import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest_ros import REPO, Collector, RosSession, node_log, start_node, stop_process

pytestmark = [pytest.mark.slow, pytest.mark.ros]

PKG = 'grinding_force_estimator'
#: What ``git clone`` gives the workspace: the package's tracked top-level entries it needs.
SOURCES = ('setup.py', 'setup.cfg', 'package.xml', 'resource', PKG, 'config', 'launch',
           'models')
#: ``ros2 run PKG EXE ARGS...`` as ros2cli does it (ament index lookup, then exec).
ROS2_SHIM = '''ros2() {
  if [ "$1" != run ]; then echo "ros2 $1: not available here" >&2; return 2; fi
  local prefix
  prefix="$(python3 -c 'import sys; from ament_index_python.packages import \\
get_package_prefix; print(get_package_prefix(sys.argv[1]))' "$2")" || return 1
  local exe="$prefix/lib/$2/$3"; shift 3
  exec "$exe" "$@"
}
'''


def readme_commands():
    """The shell commands of README.md's "On a robot PC" block (continuation lines joined,
    runs of blanks as one)."""
    text = (REPO / 'README.md').read_text()
    section = text[text.index('## On a robot PC'):]
    block = re.search(r'```sh\n(.*?)```', section, re.S).group(1)
    return [' '.join(c.split()) for c in block.replace('\\\n', ' ').splitlines()
            if c.strip() and not c.strip().startswith('#')]


def _env(home):
    """The environment of a shell on the robot PC: this interpreter's bin first on PATH (its
    python3 has rclpy, as /opt/ros/jazzy's would), no PYTHONPATH of the test run."""
    env = {k: v for k, v in os.environ.items() if k not in ('PYTHONPATH', 'AMENT_PREFIX_PATH',
                                                             'COLCON_PREFIX_PATH')}
    env['HOME'] = str(home)
    env['PATH'] = f'{Path(sys.executable).parent}{os.pathsep}{env.get("PATH", "")}'
    return env


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    """``~/ws`` after the README's clone and build commands; returns (home, commands after
    the build)."""
    if not (Path(sys.executable).parent / 'colcon').exists():
        pytest.skip('colcon is not installed in this Python environment')
    home = tmp_path_factory.mktemp('home')
    commands = readme_commands()
    source_ros, clone, rosdep, build = commands[:4]
    # the ROS environment first (here _env stands in for it: this interpreter has rclpy)
    assert source_ros == 'source /opt/ros/jazzy/setup.bash', source_ros
    assert rosdep == ('cd ~/ws && rosdep install --from-paths src --ignore-src -y '
                      '--dependency-types buildtool --dependency-types exec'), rosdep
    assert clone.startswith('mkdir -p ~/ws/src && cd ~/ws/src && git clone') \
        and clone.endswith(f' {PKG}'), clone
    src = home / 'ws' / 'src' / PKG
    src.mkdir(parents=True)
    for name in SOURCES:
        p = REPO / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=shutil.ignore_patterns(
                '__pycache__', '*.pyc', '.*'))
        else:
            shutil.copy2(p, src / name)
    assert build == f'cd ~/ws && colcon build --packages-select {PKG}', build
    out = subprocess.run(['bash', '-c', build], env=_env(home), cwd=str(home),
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, (out.stdout[-3000:], out.stderr[-3000:],
                                 'requirements-dev.txt has the colcon extensions it needs')
    return home, commands[4:]


def test_build_gives_the_installed_layout(workspace):
    home, _ = workspace
    prefix = home / 'ws' / 'install' / PKG
    lib, share = prefix / 'lib' / PKG, prefix / 'share' / PKG
    for exe in ('force_estimator', 'force_estimator_managed', 'impedance_controller',
                'fake_ft_sensor', 'gfe'):
        assert (lib / exe).is_file() and os.access(lib / exe, os.X_OK), exe
    assert (share / 'package.xml').is_file()
    assert {p.name for p in (share / 'config').iterdir()} == {
        'force_estimator.yaml', 'impedance_controller.yaml', 'fake_ft_sensor.yaml'}
    assert {p.name for p in (share / 'models').iterdir()} >= {'fused.npz', 'cnn_ms.npz'}
    assert {p.name for p in (share / 'launch').iterdir()} == {
        'grinding.launch.py', 'force_estimator.launch.py'}
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PKG).is_file()
    assert (home / 'ws' / 'install' / 'setup.bash').is_file()
    site = next((prefix / 'lib').glob('python3*/site-packages'))
    assert (site / PKG / 'nodes' / 'force_estimator_managed.py').is_file()


def _start(home, commands, tmp_path, name):
    """``cd ~/ws``, then ``commands`` (``source install/setup.bash``, ``ros2 run ...``) in
    one bash, as typed; returns the process (the node, after exec)."""
    script = ROS2_SHIM + 'cd ~/ws\n' + '\n'.join(commands) + '\n'
    return start_node(None, argv=['bash', '-c', script], env=_env(home),
                      log_path=tmp_path / f'{name}.log')


def _drive(proc, frame='wrist'):
    """Publish 600 samples to the node; returns (outputs received, its /diagnostics
    key-values with 'samples in' 600)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import QoSProfile
    from grinding_force_estimator.io.cdr import encode_wrench
    s = RosSession('colcon_test')
    try:
        out = Collector(s, WrenchStamped, '/ft_sensor/wrench_filtered', raw=True)
        diag = Collector(s, DiagnosticArray, '/diagnostics')
        pub = s.node.create_publisher(WrenchStamped, '/ft_sensor/wrench',
                                      QoSProfile(depth=1000))
        assert s.spin_until(lambda: pub.get_subscription_count() > 0
                            and out.sub.get_publisher_count() > 0 or proc.poll() is not None,
                            timeout=90), node_log(proc)
        assert proc.poll() is None, node_log(proc)
        # matched here is not yet matched there: a best-effort sample sent before the node's
        # reader knows this writer is dropped (seen: the first 10); let discovery settle
        s.spin_until(lambda: False, timeout=1.0)
        n = 600
        for i in range(n):
            fz = 4.0 + np.sin(2 * np.pi * 115.0 * i / 1000.0)
            pub.publish(encode_wrench(1_000_000_000 + i * 1_000_000, frame,
                                      [0.0, 0.0, fz, 0.0, 0.0, 0.0]))
            time.sleep(0.001)       # a sensor's pace: the best-effort input drops none
            if i % 20 == 19:
                s.spin_until(lambda: False, timeout=0.001)

        def stats():
            for arr in diag.messages:
                for st in arr.status:
                    kv = {v.key: v.value for v in st.values}
                    if st.name.endswith(': force estimation') and kv.get('samples in') == \
                            str(n):
                        return kv
        assert s.spin_until(lambda: len(out) >= n and stats() is not None, timeout=60), \
            (len(out), node_log(proc))
        return out.take_raw(), stats()
    finally:
        s.close()


@pytest.mark.parametrize('variant', ['readme', 'no-parameters'])
def test_installed_node_started_as_written_publishes_with_the_fused_model(workspace, tmp_path,
                                                                          variant):
    from grinding_force_estimator.io.cdr import decode_wrench
    home, commands = workspace
    run = [c for c in commands if not c.startswith('ros2 launch')]
    assert [c for c in commands if c.startswith('ros2 launch')] == [
        f'ros2 launch {PKG} force_estimator.launch.py input_topic:=/my_ft_driver/wrench']
    assert run[0] == 'source install/setup.bash', run
    node_cmd = run[1]
    assert node_cmd.startswith(f'ros2 run {PKG} force_estimator'), node_cmd
    if variant == 'no-parameters':
        node_cmd = f'ros2 run {PKG} force_estimator'
    else:
        assert '--params-file' in shlex.split(node_cmd)
    share = home / 'ws' / 'install' / PKG / 'share' / PKG
    proc = _start(home, [run[0], node_cmd], tmp_path, variant)
    try:
        outputs, kv = _drive(proc)
    finally:
        code = stop_process(proc)
    log = node_log(proc)
    assert code == 0, log
    assert len(outputs) == 600
    assert [decode_wrench(b)[1] for b in outputs[:1]] == ['wrist']
    assert (kv['model kind'], kv['model path']) == ('fused', str(share / 'models' /
                                                                 'fused.npz')), kv
    assert f"model 'fused' (fused) from {share / 'models' / 'fused.npz'}" in log, log
    assert kv['sensor frame'] == 'wrist'
