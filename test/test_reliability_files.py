"""Reliability: bad model files are refused everywhere, and a pickle payload never runs.

Every bad file is tried on the real ``force_estimator`` console entry point (a subprocess,
started in parallel to keep the run short): it must exit non-zero with a FATAL line naming
the reason. ``gfe evaluate --model`` and ``gfe replay --model`` must refuse the same files
with exit code 2 and leave no output. A file whose unpickling would create a marker file
checks that the payload never runs (the marker must not exist afterwards).
"""

import os
import pickle
import time
import zipfile

import numpy as np
import pytest
import torch

from grinding_force_estimator import bags, models as M
from grinding_force_estimator import training as T
from grinding_force_estimator.cli import main as gfe

from conftest_ros import node_log, start_node, stop_process


class _Payload:
    """Unpickling this calls ``open(marker, 'w')``: creates the marker file."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, 'w'))


def _rewrite(good, out, mutate):
    import json
    payload = torch.load(good, weights_only=True)
    meta = json.loads(payload['meta'])
    mutate(payload, meta)
    payload['meta'] = json.dumps(meta)
    torch.save(payload, out)
    return out


def _make_bad_files(d):
    """{case: (path, marker or None, expected message fragment)} in directory ``d``."""
    good = M.build_estimator('cnn_ms', seed=0).save(d / 'good.pt')
    data = good.read_bytes()
    cases = {}
    cases['missing'] = (d / 'missing.pt', None, "missing.pt' does not exist")
    (d / 'truncated.pt').write_bytes(data[:len(data) // 2])
    cases['truncated'] = (d / 'truncated.pt', None, 'cannot load model file')
    (d / 'empty.pt').write_bytes(b'')
    cases['empty'] = (d / 'empty.pt', None, 'cannot load model file')
    (d / 'garbage.pt').write_bytes(np.random.default_rng(0).bytes(4096))
    cases['corrupt'] = (d / 'garbage.pt', None, 'cannot load model file')
    # corrupt inside the zip: the weights record overwritten, the archive still opens
    inner = bytearray(data)
    i = data.find(b'data/0')
    inner[i + 200:i + 400] = b'\xff' * 200
    (d / 'inner.pt').write_bytes(bytes(inner))
    cases['corrupt_inside_zip'] = (d / 'inner.pt', None, 'cannot load model file')
    _rewrite(good, d / 'future.pt', lambda p, m: p.__setitem__('format_version', 99))
    cases['future_version'] = (d / 'future.pt', None, 'format_version 99')

    def wrong_bands(p, m):
        m['feature_config']['drop_low'] = 2          # 48 mel bands; weights expect 45
    _rewrite(good, d / 'bands.pt', wrong_bands)
    cases['config_does_not_fit'] = (d / 'bands.pt', None, 'does not fit')

    def wrong_weights(p, m):
        key = sorted(p['state'])[0]
        p['state'][key] = torch.zeros(3, 3)
    _rewrite(good, d / 'weights.pt', wrong_weights)
    cases['weights_do_not_fit'] = (d / 'weights.pt', None, 'does not fit')
    torch.save({'weights': torch.zeros(3)}, d / 'other.pt')
    cases['not_a_model'] = (d / 'other.pt', None, 'not a grinding_force_estimator model')
    # pickle payloads: torch zip format, legacy torch format, a bare pickle
    for name, save in (
            ('pickle_zip', lambda obj, p: torch.save(obj, p)),
            ('pickle_legacy', lambda obj, p: torch.save(obj, p,
                                                        _use_new_zipfile_serialization=False)),
            ('pickle_bare', lambda obj, p: p.write_bytes(pickle.dumps(obj)))):
        marker = d / f'{name}.marker'
        path = d / f'{name}.pt'
        save({'format': M.FORMAT, 'format_version': 1, 'meta': '{}',
              'state': {'x': _Payload(marker)}}, path)
        cases[name] = (path, marker, 'cannot load model file')
    assert zipfile.is_zipfile(d / 'pickle_zip.pt')
    assert not zipfile.is_zipfile(d / 'pickle_legacy.pt')
    return good, cases


@pytest.fixture(scope='module')
def bad_files(tmp_path_factory):
    d = tmp_path_factory.mktemp('bad_models')
    good, cases = _make_bad_files(d)
    # the markers really work: unpickling without weights_only creates them
    probe = d / 'probe.marker'
    torch.save({'x': _Payload(probe)}, d / 'probe.pt')
    torch.load(d / 'probe.pt', weights_only=False)
    assert probe.exists()
    return good, cases


CASES = ['missing', 'truncated', 'empty', 'corrupt', 'corrupt_inside_zip', 'future_version',
         'config_does_not_fit', 'weights_do_not_fit', 'not_a_model', 'pickle_zip',
         'pickle_legacy', 'pickle_bare']
#: Known bugs in models.load_model (see docs/reliability.md); strict: fixing them flags here.
KNOWN_BUGS = {}


def _cases(names):
    return [pytest.param(c, marks=pytest.mark.xfail(strict=True, reason=KNOWN_BUGS[c]))
            if c in KNOWN_BUGS else c for c in names]


@pytest.mark.parametrize('case', _cases(CASES))
def test_load_model_refuses(bad_files, case):
    _, cases = bad_files
    path, marker, message = cases[case]
    with pytest.raises(M.ModelFileError, match=message.replace("'", '.')):
        M.load_model(path)
    assert marker is None or not marker.exists()


#: Start-up through the real entry point: one of each family (each process imports torch).
NODE_CASES = ['missing', 'truncated', 'empty', 'corrupt_inside_zip', 'future_version',
              'config_does_not_fit', 'pickle_zip', 'pickle_legacy']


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
@pytest.mark.parametrize('case', _cases(NODE_CASES))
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
    return T.write_synthetic_dataset(tmp_path_factory.mktemp('ds') / 'data', n_train=1,
                                     n_test=1, seconds=2.0)


@pytest.mark.parametrize('case', ['truncated', 'future_version', 'config_does_not_fit',
                                  'pickle_zip', 'pickle_legacy', 'pickle_bare'])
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
    assert bags.TOPIC_FILTERED in bags.read_bag(out).series


def test_model_write_failure_leaves_no_model(tiny_dataset, tmp_path, monkeypatch, capsys):
    """A write that fails half way (disk full) leaves nothing at --out that could load."""
    real_save = torch.save

    def half_save(obj, f, *a, **k):
        real_save(obj, f, *a, **k)
        data = open(f, 'rb').read()
        open(f, 'wb').write(data[:len(data) // 2])
        raise OSError(28, 'No space left on device')
    monkeypatch.setattr(torch, 'save', half_save)
    out = tmp_path / 'model.pt'
    code = gfe(['train', '--data', str(tiny_dataset), '--model', 'cnn_ms', '--out', str(out),
                '--epochs', '1', '--no-cache'])
    err = capsys.readouterr().err
    assert code == 2 and 'cannot write model file' in err, err
    assert not out.exists()


def test_write_failure_cleans_temporary_files(tiny_dataset, tmp_path, monkeypatch, capsys):
    def failing_save(obj, f, *a, **k):
        open(f, 'wb').write(b'PK\x03\x04 partial')
        raise OSError(28, 'No space left on device')
    monkeypatch.setattr(torch, 'save', failing_save)
    est = M.build_estimator('cnn_ms', seed=0)
    out = tmp_path / 'models'
    out.mkdir()
    with pytest.raises(OSError):
        est.save(out / 'model.pt')
    from grinding_force_estimator import evaluation as E
    real_write = type(out).write_text

    def half_write(self, text, *a, **k):
        real_write(self, text[:len(text) // 2], *a, **k)
        raise OSError(28, 'No space left on device')
    monkeypatch.setattr(type(out), 'write_text', half_write)
    with pytest.raises(Exception, match='cannot write'):
        E.write_json(out / 'metrics.json', {'a': 1})
    assert not os.listdir(out), f'temporary files left behind: {os.listdir(out)}'


def test_metrics_write_failure_leaves_no_json(tiny_dataset, tmp_path, monkeypatch, capsys):
    good = M.build_estimator('cnn_ms', seed=0).save(tmp_path / 'm' / 'good.pt')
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
    assert not js.exists()
