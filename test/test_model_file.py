"""The model file: format 2 round trip for every kind, numpy alone reads it, format 1 (torch)
still loads and converts, every refusal, and a pickle payload never runs."""

import subprocess
import sys
import zipfile

import numpy as np
import pytest

from bad_models import any_estimator, check_markers_work, full_disk, make_bad_files, torch_v1
from grinding_force_estimator.estimator import model_file as MF
from grinding_force_estimator.cli import main as gfe
from grinding_force_estimator.errors import ModelFileError
from grinding_force_estimator.estimator.runtime import KINDS
from grinding_force_estimator.estimator.model_file import save_model

RNG = np.random.default_rng(11)


def _any(kind):
    return any_estimator(kind, rng=RNG)


@pytest.mark.parametrize('kind', KINDS)
def test_round_trip_every_kind(tmp_path, kind):
    est = _any(kind)
    path = save_model(tmp_path / f'{kind}.npz', est, training={'epochs': 3, 'seed': 1})
    loaded = MF.load_model(path)
    assert loaded.kind == kind and loaded.feature_config == est.feature_config
    assert loaded.meta['training'] == {'epochs': 3, 'seed': 1}
    assert MF.file_format_version(path) == 2
    x = RNG.normal(1.0, 0.5, 900)
    np.testing.assert_array_equal(loaded.estimate_signal(x), est.estimate_signal(x))
    if kind == 'fused':
        assert loaded.fusion == est.fusion
    assert not list(tmp_path.glob('.*tmp*'))


def test_numpy_reads_the_file_without_pickle(tmp_path):
    est = _any('cnn_ms')
    path = save_model(tmp_path / 'm.npz', est)
    with np.load(path, allow_pickle=False) as z:
        assert set(z.files) == {'meta.json'} | set(est.weights)
        np.testing.assert_array_equal(z['1.weight'], est.weights['1.weight'])
    with zipfile.ZipFile(path) as z:
        assert all(i.compress_type == zipfile.ZIP_STORED for i in z.infolist())


def test_format_1_torch_files_load_and_convert(tmp_path, capsys):
    est = _any('cnn_ms')
    old = torch_v1(est, tmp_path / 'old.pt')
    assert MF.file_format_version(old) == 1
    x = RNG.normal(1.0, 0.5, 800)
    np.testing.assert_array_equal(MF.load_model(old).estimate_signal(x), est.estimate_signal(x))
    new = tmp_path / 'new.npz'
    assert gfe(['model', 'convert', str(old), str(new)]) == 0
    assert MF.file_format_version(new) == 2
    np.testing.assert_array_equal(MF.load_model(new).estimate_signal(x), est.estimate_signal(x))
    assert gfe(['model', 'info', str(new)]) == 0
    out = capsys.readouterr().out
    assert 'kind cnn_ms' in out and 'format 2' in out and '5021 parameters' in out


def test_the_runtime_imports_no_torch(tmp_path):
    path = save_model(tmp_path / 'f.npz', _any('fused'))
    code = ('import sys, numpy as np\n'
            'from grinding_force_estimator.estimator.model_file import load_model\n'
            'from grinding_force_estimator.estimator.pipeline import EstimatorPipeline\n'
            f'est = load_model({str(path)!r})\n'
            'p = EstimatorPipeline(est)\n'
            'for i in range(600): p.step(10**9 + i * 10**6, "f", (0, 0, 1.0, 0, 0, 0))\n'
            'print("torch" in sys.modules, "scipy" in sys.modules, p.ready)\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ['False', 'False', 'True']


@pytest.fixture(scope='module')
def bad_files(tmp_path_factory):
    d = tmp_path_factory.mktemp('bad_models')
    assert check_markers_work(d)
    return make_bad_files(d)


@pytest.mark.parametrize('case', ['missing', 'truncated', 'empty', 'corrupt',
                                  'corrupt_inside_zip', 'future_version', 'unknown_kind',
                                  'config_does_not_fit', 'weights_do_not_fit',
                                  'non_finite_weights', 'not_a_model', 'pickle_npy',
                                  'pickle_zip', 'pickle_legacy', 'pickle_bare'])
def test_load_model_refuses(bad_files, case):
    _, cases = bad_files
    path, marker, message = cases[case]
    with pytest.raises(ModelFileError, match=message.replace("'", '.').replace('(', r'\(')
                       .replace(')', r'\)')) as err:
        MF.load_model(path)
    assert path.name in str(err.value)
    assert marker is None or not marker.exists(), f'the pickle payload ran: {marker}'


def test_a_failed_write_leaves_nothing(tmp_path, monkeypatch):
    est = _any('cnn_ms')
    out = tmp_path / 'models'
    out.mkdir()
    full_disk(monkeypatch)
    with pytest.raises(OSError, match='No space left'):
        save_model(out / 'model.npz', est)
    assert not list(out.iterdir())


def test_shipped_models_are_format_2_and_the_default_is_fused():
    default = MF.shipped_model_path()
    assert default.name == MF.SHIPPED_DEFAULT and MF.file_format_version(default) == 2
    assert MF.load_model(default).kind == 'fused'
    assert MF.load_model(MF.shipped_model_path(MF.SHIPPED_MS)).kind == 'cnn_ms'
