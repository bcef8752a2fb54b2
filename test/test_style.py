"""House style that tools can check: no undefined or unused names (pyflakes) and lines of at
most 99 columns in every Python file of the repository."""

import subprocess
import sys

from conftest_ros import REPO


def _python_files():
    out = subprocess.run(['git', 'ls-files', '*.py'], cwd=REPO, capture_output=True,
                         text=True, check=True).stdout.split()
    return [REPO / p for p in out if (REPO / p).is_file()]


def test_pyflakes_finds_nothing():
    run = subprocess.run([sys.executable, '-m', 'pyflakes', *map(str, _python_files())],
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr


def test_lines_are_at_most_99_columns():
    long = [f'{p.relative_to(REPO)}:{i}' for p in _python_files()
            for i, line in enumerate(p.read_text().splitlines(), 1) if len(line) > 99]
    assert not long, long


ROS_MODULES = ('rclpy', 'geometry_msgs', 'std_msgs', 'std_srvs', 'sensor_msgs',
               'diagnostic_msgs', 'nav_msgs', 'rcl_interfaces', 'builtin_interfaces',
               'lifecycle_msgs', 'launch', 'launch_ros')


def test_only_the_nodes_import_ros():
    """Features, models, training, the controller, the simulator, io and the tools stay free
    of rclpy and ROS messages: everything that imports them lives under nodes/."""
    import ast
    pkg = REPO / 'grinding_force_estimator'
    bad = []
    for path in pkg.rglob('*.py'):
        if (pkg / 'nodes') in path.parents:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            bad += [f'{path.relative_to(REPO)}:{node.lineno} {n}' for n in names
                    if n.split('.')[0] in ROS_MODULES]
    assert not bad, bad
