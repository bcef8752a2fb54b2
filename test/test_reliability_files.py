"""Reliability: bad model files are refused everywhere, and a pickle payload never runs.

Every bad file is tried on the real ``force_estimator`` console entry point (a subprocess,
started in parallel to keep the run short): it must exit non-zero with a FATAL line naming
the reason. ``gfe evaluate --model`` and ``gfe replay --model`` must refuse the same files
with exit code 2 and leave no output. A file whose unpickling would create a marker file
checks that the payload never runs (the marker must not exist afterwards).
"""

import os
import time

import pytest

from bad_models import check_markers_work, full_disk, make_bad_files
from grinding_force_estimator.training.synthetic import write_synthetic_dataset
from grinding_force_estimator.cli import main as gfe
from grinding_force_estimator.io import bags
from grinding_force_estimator.training.network import build_estimator

from conftest_ros import node_log, start_node, stop_process
from grinding_force_estimator.io import topics
from grinding_force_estimator.estimator.model_file import save_model


@pytest.fixture(scope='module')
def bad_files(tmp_path_factory):
    d = tmp_path_factory.mktemp('bad_models')
    assert check_markers_work(d)
    return make_bad_files(d)


#: Start-up through the real entry point: one of each family.
NODE_CASES = ['missing', 'truncated', 'empty', 'corrupt_inside_zip', 'future_version',
              'config_does_not_fit', 'pickle_npy', 'pickle_zip', 'pickle_legacy']


@pytest.fixture(scope='module')
def node_runs(bad_files, tmp_path_factory):
    """Start one force_estimator per bad file (in parallel); {case: (exit code, log)}."""
    _, cases = bad_files
    logs = tmp_path_factory.mktemp('node_logs')
    procs = {}
    results = {}
    try:
        for case in NODE_CASES:
            procs[case] = start_node('grinding_force_estimator.nodes.force_estimator',
                                     ['-p', f'model_path:={cases[case][0]}'],
                                     log_path=logs / f'{case}.log')
        # done = exited, or started (it logs 'warming up' once the model is loaded)
        deadline = time.monotonic() + 120
        pending = dict(procs)
        while pending and time.monotonic() < deadline:
            for case, proc in list(pending.items()):
                if proc.poll() is not None or 'warming up' in node_log(proc):
                    pending.pop(case)
            time.sleep(0.2)
        for case, proc in procs.items():
            results[case] = (proc.poll(), node_log(proc))
    finally:
        for proc in procs.values():
            stop_process(proc)
    return results


@pytest.mark.ros
@pytest.mark.parametrize('case', NODE_CASES)
def test_node_refuses_bad_model_file_at_start_up(bad_files, node_runs, case):
    _, cases = bad_files
    _, marker, message = cases[case]
    code, log = node_runs[case]
    assert code is not None, f'node still running with a {case} model file:\n{log}'
    assert code == 1, log
    assert 'FATAL' in log and 'cannot start: ModelFileError' in log, log
    assert message in log, log
    assert 'Traceback' not in log, log
    if marker is not None:
        assert not marker.exists(), f'the pickle payload ran: {marker}'


@pytest.fixture(scope='module')
def tiny_dataset(tmp_path_factory):
    return write_synthetic_dataset(tmp_path_factory.mktemp('ds') / 'data', n_train=1,
                                     n_test=1, seconds=2.0)


@pytest.mark.parametrize('case', ['truncated', 'future_version', 'config_does_not_fit',
                                  'pickle_npy', 'pickle_zip', 'pickle_legacy', 'pickle_bare'])
def test_evaluate_and_replay_refuse_bad_model(bad_files, tiny_dataset, tmp_path, capsys, case):
    _, cases = bad_files
    path, marker, message = cases[case]
    js = tmp_path / 'metrics.json'
    assert gfe(['evaluate', '--model', str(path), '--data', str(tiny_dataset),
                '--json', str(js)]) == 2
    err = capsys.readouterr().err
    assert 'gfe evaluate: error:' in err and message in err, err
    assert not js.exists()
    out = tmp_path / 'out_bag'
    bag = tiny_dataset / 'test' / 'test_000'
    assert gfe(['replay', str(bag), '--out', str(out), '--model', str(path)]) == 2
    err = capsys.readouterr().err
    assert 'gfe replay: error:' in err and message in err, err
    assert not out.exists() and not list(tmp_path.glob('.out_bag*'))
    if marker is not None:
        assert not marker.exists(), f'the pickle payload ran: {marker}'


def test_good_model_still_works(bad_files, tiny_dataset, tmp_path):
    """Control: the same commands succeed with the good file (the refusals are specific)."""
    good, _ = bad_files
    js = tmp_path / 'metrics.json'
    assert gfe(['evaluate', '--model', str(good), '--data', str(tiny_dataset),
                '--json', str(js), '--stride', '8']) == 0
    assert js.is_file()
    out = tmp_path / 'out.mcap'
    assert gfe(['replay', str(tiny_dataset / 'test' / 'test_000'), '--out', str(out),
                '--model', str(good)]) == 0
    assert topics.FILTERED in bags.read_bag(out).series


def test_model_write_failure_leaves_no_model(tiny_dataset, tmp_path, monkeypatch, capsys):
    """A write that fails half way (disk full) leaves nothing at --out that could load."""
    full_disk(monkeypatch)
    out = tmp_path / 'model.npz'
    code = gfe(['train', '--data', str(tiny_dataset), '--model', 'cnn_ms', '--out', str(out),
                '--epochs', '1', '--no-cache'])
    err = capsys.readouterr().err
    assert code == 2 and 'cannot write model file' in err, err
    assert not out.exists() and os.listdir(tmp_path) == []


def test_metrics_write_failure_leaves_no_json(tiny_dataset, tmp_path, monkeypatch, capsys):
    good = save_model(tmp_path / 'm' / 'good.npz', build_estimator('cnn_ms', seed=0))
    out_dir = tmp_path / 'out'
    out_dir.mkdir()
    real_write = type(out_dir).write_text

    def half_write(self, text, *a, **k):
        real_write(self, text[:len(text) // 2], *a, **k)
        raise OSError(28, 'No space left on device')
    monkeypatch.setattr(type(out_dir), 'write_text', half_write)
    js = out_dir / 'metrics.json'
    code = gfe(['evaluate', '--model', str(good), '--data', str(tiny_dataset), '--json',
                str(js), '--stride', '8'])
    err = capsys.readouterr().err
    assert code == 2 and 'cannot write' in err, err
    assert not js.exists() and os.listdir(out_dir) == []
