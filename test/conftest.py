"""Test-suite set-up shared by every test module.

DDS isolation: before anything imports rclpy, every test run gets its own ROS_DOMAIN_ID and
discovery limited to this host, so parallel runs never see each other's nodes.
"""

import os
import random

import pytest

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(random.SystemRandom().randint(1, 101)))
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
os.environ.setdefault('MPLBACKEND', 'Agg')


#: Reruns of a DDS test (GFE_DDS_RERUNS=0 to see every first failure).
DDS_RERUNS = int(os.environ.get('GFE_DDS_RERUNS', '1'))


def pytest_collection_modifyitems(config, items):
    """Tests over DDS with real 1 kHz nodes are timing-sensitive on a shared 2-core machine
    (a scheduling hiccup can trip a 20 ms watchdog or drop a best-effort sample): they get
    one rerun (pytest-rerunfailures). Every test that needed it is named at the end of the
    run, so a regression that passes on the rerun does not go unseen."""
    for item in items:
        if DDS_RERUNS and item.get_closest_marker('ros') is not None:
            item.add_marker(pytest.mark.flaky(reruns=DDS_RERUNS, reruns_delay=2))


_RERUNS = []


def pytest_runtest_logreport(report):
    """Keep why a rerun attempt failed: the summary names it (a rerun hides the traceback)."""
    if report.outcome == 'rerun':
        lines = report.longreprtext.splitlines()
        errors = [ln for ln in lines if ln.startswith('E ')][:8]
        _RERUNS.append((report.nodeid, errors + lines[-1:]))


def pytest_terminal_summary(terminalreporter):
    if _RERUNS:
        terminalreporter.section('DDS tests that needed a rerun')
        for nodeid, lines in _RERUNS:
            terminalreporter.write_line(f'RERUN {nodeid}')
            for line in lines:
                terminalreporter.write_line('    ' + line[:300])
        terminalreporter.write_line(f'{len(_RERUNS)} test(s) passed or failed only after a '
                                    'rerun: look at them before trusting this run')


# ----- shared fixtures: DDS tests ------------------------------------------------------------
@pytest.fixture()
def ros_session(request):
    """A :class:`conftest_ros.RosSession` whose helper node is named after the test module."""
    from conftest_ros import RosSession
    s = RosSession(request.module.__name__.rpartition('.')[2].removeprefix('test_'))
    yield s
    s.close()


@pytest.fixture(scope='module')
def untrained_model_file(tmp_path_factory):
    """An untrained CNN+MS model file (seed 0): the node's mechanics without a trained law."""
    from grinding_force_estimator.estimator.model_file import save_model
    from grinding_force_estimator.training.network import build_estimator
    path = tmp_path_factory.mktemp('model') / 'm.npz'
    save_model(path, build_estimator('cnn_ms', seed=0))
    return path


# ----- shared fixtures: the fused model kind's training and evaluation tests ------------------
@pytest.fixture(scope='module')
def syn_data(tmp_path_factory):
    """A tiny synthetic dataset (``training.write_synthetic_dataset``)."""
    from grinding_force_estimator.training.synthetic import write_synthetic_dataset
    return write_synthetic_dataset(tmp_path_factory.mktemp('synthetic') / 'data', n_train=4,
                                     n_test=2, seconds=3.0)


@pytest.fixture(scope='module')
def syn_fused(syn_data, tmp_path_factory):
    """A fused model trained on it with ``gfe train --model fused`` (2 epochs: seconds)."""
    from grinding_force_estimator.cli import main
    out = tmp_path_factory.mktemp('fused') / 'fused.npz'
    assert main(['train', '--data', str(syn_data), '--model', 'fused', '--epochs',
                 '2', '--out', str(out)]) == 0
    return out
