"""package.xml resolves with rosdep, and the nodes' run dependencies are what they import.

* Every key (every dependency tag, with or without a condition) is a Jazzy rosdep key: it is in
  test/data/rosdep-jazzy-keys.txt (rosdistro's base.yaml and python.yaml keys plus the jazzy
  package names); catkin_pkg, the parser rosdep uses, reads the file without errors.
* The unconditional exec_depend keys are exactly what the run-time nodes (force_estimator,
  force_estimator_managed, impedance_controller) import from their own code while they start
  and handle messages, plus what the launch files import; none of the simulator's, the tools'
  or the tests' packages gets imported by those nodes. They come with GFE_SIM=1 / GFE_TOOLS=1
  (conditions) or as test_depend.
* setup.py's install_requires lists only what the runtime needs from pip (numpy).
"""

import ast
import json
import subprocess
import sys

import pytest

from conftest_ros import REPO

KEYS_FILE = REPO / 'test' / 'data' / 'rosdep-jazzy-keys.txt'
#: Never imported by the run-time nodes: the simulator's, the tools' and the tests' packages.
FORBIDDEN = ('torch', 'mujoco', 'rosbags', 'mcap', 'mcap_ros2', 'scipy', 'matplotlib',
             'librosa', 'pytest')
#: Python module -> rosdep key, where they differ.
MODULE_KEYS = {'numpy': 'python3-numpy'}


def _package(env=None):
    from catkin_pkg.package import parse_package
    pkg = parse_package(str(REPO / 'package.xml'))      # validates; raises on errors
    pkg.evaluate_conditions(dict(env or {}))
    return pkg


def _keys():
    lines = KEYS_FILE.read_text().splitlines()
    assert lines[0].startswith('# ') and 'rosdistro' in lines[0], 'provenance line first'
    return {ln.strip() for ln in lines if ln.strip() and not ln.startswith('#')}


def _all_dependencies(pkg):
    return [d for kind in ('buildtool_depends', 'build_depends', 'build_export_depends',
                           'buildtool_export_depends', 'exec_depends', 'test_depends',
                           'doc_depends') for d in getattr(pkg, kind)]


def test_every_key_resolves_with_rosdep():
    keys = _keys()
    assert len(keys) > 4000 and {'rclpy', 'python3-numpy', 'python3-mujoco-pip'} <= keys
    pkg = _package()
    unknown = sorted({d.name for d in _all_dependencies(pkg)} - keys)
    assert unknown == [], f'not rosdep keys of Jazzy: {unknown}'
    assert pkg.name == 'grinding_force_estimator'
    assert pkg.exports[0].tagname == 'build_type' and pkg.exports[0].content == 'ament_python'


def _exec_keys(env=None):
    pkg = _package(env)
    return {d.name for d in pkg.exec_depends if d.evaluated_condition}


def test_conditions_add_the_simulator_and_the_tools_only_when_asked():
    run = _exec_keys()
    assert not run & {'python3-mujoco-pip', 'python3-pytorch-pip', 'python3-rosbags-pip',
                      'python3-scipy', 'python3-matplotlib'}
    assert _exec_keys({'GFE_SIM': '1'}) - run == {'python3-mujoco-pip', 'python3-scipy'}
    assert _exec_keys({'GFE_TOOLS': '1'}) - run == {
        'python3-pytorch-pip', 'python3-rosbags-pip', 'mcap-ros2-support', 'python3-scipy',
        'python3-matplotlib'}
    tests = {d.name for d in _package().test_depends}
    assert {'python3-pytest', 'python3-mujoco-pip', 'python3-pytorch-pip'} <= tests


#: Run in a fresh interpreter: records every import made by the package's own modules (the
#: importing module's __name__ starts with the package), starts the run-time nodes and drives
#: their callbacks, then prints the imports and the top-level modules loaded.
_PROBE = r'''
import builtins, json, sys
PKG = 'grinding_force_estimator'
direct = set()
_import = builtins.__import__

def recording(name, globals=None, locals=None, fromlist=(), level=0):
    if level == 0 and globals and str(globals.get('__name__', '')).startswith(PKG):
        direct.add(name.split('.')[0])
    return _import(name, globals, locals, fromlist, level)

builtins.__import__ = recording
import rclpy
from rclpy.parameter import Parameter
from grinding_force_estimator.io.cdr import encode_joint_state, encode_wrench
from grinding_force_estimator.nodes.force_estimator import ForceEstimatorNode
from grinding_force_estimator.nodes.force_estimator_managed import ManagedForceEstimatorNode
from grinding_force_estimator.nodes.impedance_controller import ImpedanceControllerNode
rclpy.init()
est = ForceEstimatorNode()
for i in range(700):
    est._on_raw(encode_wrench(10 ** 9 + i * 10 ** 6, 'ft', [0.0, 0.0, 3.0, 0.0, 0.0, 0.0]))
est._on_diagnostics()
est._on_bias_timer()
est.set_parameters([Parameter('passthrough', value='lowpass'), Parameter('saturation_n',
                                                                         value=50)])
est._on_raw(encode_wrench(10 ** 9 + 700 * 10 ** 6, 'ft', [0.0] * 6))
managed = ManagedForceEstimatorNode(node_name='managed')
managed.trigger_configure()
managed.trigger_activate()
managed._on_raw(encode_wrench(10 ** 9, 'ft', [0.0] * 6))
managed.trigger_deactivate()
managed.trigger_cleanup()
ctrl = ImpedanceControllerNode()
ctrl._on_force(encode_wrench(10 ** 9, 'ft', [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]))
ctrl._on_state(encode_joint_state(10 ** 9, '', ['x', 'y', 'z'], [0.0] * 3, [0.0] * 3))
ctrl._on_diagnostics()
for n in (est, managed, ctrl):
    n.destroy_node()
rclpy.shutdown()
print(json.dumps({'direct': sorted(direct),
                  'loaded': sorted({m.split('.')[0] for m in sys.modules})}))
'''


@pytest.fixture(scope='module')
def run_time_imports():
    out = subprocess.run([sys.executable, '-c', _PROBE], capture_output=True, text=True,
                         timeout=180, cwd=str(REPO))
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _launch_imports():
    names = set()
    for path in (REPO / 'launch').glob('*.launch.py'):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name.split('.')[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names.add(node.module.split('.')[0])
    return names - set(sys.stdlib_module_names)


def test_the_run_time_nodes_import_none_of_the_simulator_tools_or_tests(run_time_imports):
    loaded = set(run_time_imports['loaded'])
    assert loaded & set(FORBIDDEN) == set(), sorted(loaded & set(FORBIDDEN))
    assert {'rclpy', 'numpy', 'lifecycle_msgs', 'nav_msgs'} <= loaded     # the probe ran


def test_exec_depend_is_what_the_nodes_and_launch_files_import(run_time_imports):
    own = set(run_time_imports['direct']) - set(sys.stdlib_module_names) - {
        'grinding_force_estimator'}
    launch = _launch_imports()
    assert {'launch', 'launch_ros'} <= launch
    imported = {MODULE_KEYS.get(m, m) for m in own | launch}
    assert _exec_keys() == imported, (sorted(_exec_keys() - imported),
                                      sorted(imported - _exec_keys()))


def _setup_call():
    tree = ast.parse((REPO / 'setup.py').read_text())
    return next(n for n in ast.walk(tree) if isinstance(n, ast.Call)
                and getattr(n.func, 'id', None) == 'setup')


def test_install_requires_lists_only_what_the_runtime_needs_from_pip():
    kw = {k.arg: k.value for k in _setup_call().keywords}
    assert ast.literal_eval(kw['install_requires']) == ['numpy']
    extras = ast.literal_eval(kw['extras_require'])
    assert set(extras) == {'sim', 'tools'} and 'mujoco' in extras['sim']
    assert not any(r.startswith(('ros-', 'rclpy')) for reqs in extras.values() for r in reqs)
    scripts = ast.literal_eval(kw['entry_points'])['console_scripts']
    assert {s.split('=')[0].strip() for s in scripts} == {
        'gfe', 'force_estimator', 'force_estimator_managed', 'impedance_controller',
        'fake_ft_sensor'}
