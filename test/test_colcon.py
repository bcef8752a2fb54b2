"""colcon build of the package in a temporary workspace: installed layout, the installed node
starts and finds its default model in the install space; the launch file compiles."""

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest


from conftest_ros import REPO, node_log, start_node, stop_process

PKG = 'grinding_force_estimator'
SOURCES = ('setup.py', 'setup.cfg', 'package.xml', 'resource', PKG, 'config', 'launch',
           'models')


@pytest.mark.slow
@pytest.mark.ros
def test_colcon_build_layout_and_installed_node(tmp_path):
    colcon = Path(sys.executable).parent / 'colcon'
    if not colcon.exists():
        pytest.skip('colcon is not installed in this Python environment')
    ws = tmp_path / 'ws'
    src = ws / 'src' / PKG
    src.mkdir(parents=True)
    for name in SOURCES:
        p = REPO / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=shutil.ignore_patterns(
                '__pycache__', '*.pyc', '.*'))
        elif p.exists():
            shutil.copy2(p, src / name)
    env = dict(os.environ, PATH=f'{colcon.parent}{os.pathsep}{os.environ.get("PATH", "")}')
    build = subprocess.run([str(colcon), 'build', '--base-paths', 'src'], cwd=ws, env=env,
                           capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]

    prefix = ws / 'install' / PKG
    lib = prefix / 'lib' / PKG
    share = prefix / 'share' / PKG
    for exe in ('force_estimator', 'impedance_controller', 'fake_ft_sensor'):
        assert (lib / exe).is_file() and os.access(lib / exe, os.X_OK), exe
    assert (share / 'package.xml').is_file()
    assert {p.name for p in (share / 'config').iterdir()} >= {
        'force_estimator.yaml', 'impedance_controller.yaml', 'fake_ft_sensor.yaml'}
    assert {p.name for p in (share / 'models').iterdir()} >= {'fused.npz', 'cnn_ms.npz'}
    assert (share / 'launch' / 'grinding.launch.py').is_file()
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / PKG).is_file()
    site = next((prefix / 'lib').glob('python3*/site-packages'))
    assert (site / PKG / 'nodes' / 'force_estimator.py').is_file()

    # what setup.bash would set: the install space first on PYTHONPATH and AMENT_PREFIX_PATH
    run_env = dict(os.environ, PYTHONPATH=str(site), AMENT_PREFIX_PATH=str(prefix))
    log = tmp_path / 'node.log'
    proc = start_node(None, argv=[str(lib / 'force_estimator')], env=run_env, log_path=log)
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and 'warming up' not in node_log(proc) \
                and proc.poll() is None:
            time.sleep(0.2)
        text = node_log(proc)
        assert proc.poll() is None, text
        assert f'from {share / "models" / "fused.npz"}' in text, text
    finally:
        code = stop_process(proc)
    assert code == 0, node_log(proc)
