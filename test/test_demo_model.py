"""The estimator the demo's loop loads (demo/model.py): the shipped fused model as it is, or
the fused wrapper of a CNN+MS network with the one contact-gate rule above its in-air level,
the in-air estimate, and clear errors for a missing or wrong model."""

import dataclasses

import pytest

from grinding_force_estimator.training.network import build_estimator
from grinding_force_estimator.demo.config import DemoConfig
from grinding_force_estimator.training.facts import contact_gate_n
from grinding_force_estimator.estimator.model_file import SHIPPED_DEFAULT, shipped_model_path
from grinding_force_estimator.demo.model import air_estimate, air_level, load, prepare_model
from grinding_force_estimator.errors import ModelFileError, SimulationError

from demo_shared import SHORT, shipped_model
from grinding_force_estimator.estimator.model_file import save_model


def test_prepare_model_wraps_the_network_with_the_gate_above_its_air_level(tmp_path):
    cfg = DemoConfig(**SHORT)
    model_file, est, info = prepare_model(cfg, shipped_model(), tmp_path)
    assert model_file.parent == tmp_path and est.kind == 'fused'
    loaded = load(model_file)
    assert loaded.kind == 'fused'
    assert loaded.fusion.to_dict() == info['fusion']
    gate = contact_gate_n(info['air_estimate']['level_n'])
    assert loaded.fusion.contact_threshold_n == pytest.approx(gate)
    # estimator='ms': the network itself, not a wrapper
    path, est, info = prepare_model(dataclasses.replace(cfg, estimator='ms'), shipped_model())
    assert path == shipped_model() and est.kind == 'cnn_ms' and info['estimator'] == 'ms'


def test_prepare_model_default_is_the_shipped_fused_model_as_the_node_loads_it(tmp_path):
    path, est, info = prepare_model(DemoConfig(**SHORT), None, tmp_path)
    assert path == shipped_model_path(SHIPPED_DEFAULT) and est.kind == 'fused'
    assert info['fusion'] == est.fusion.to_dict() and not list(tmp_path.iterdir())
    # the shipped fused model follows the same gate rule, from its training facts
    tr = est.meta['training']
    assert est.fusion.contact_threshold_n == pytest.approx(contact_gate_n(
        tr['air_level_n'], tr['label_p1_n']))


def test_prepare_model_refuses_missing_and_wrong_models(tmp_path):
    cfg = DemoConfig(**SHORT)
    with pytest.raises(ModelFileError, match='nope.pt.*does not exist'):
        prepare_model(cfg, tmp_path / 'nope.pt')
    lpf = save_model(tmp_path / 'lpf.npz', build_estimator('lpf'))
    with pytest.raises(ModelFileError, match="is a 'lpf' model"):
        prepare_model(cfg, lpf)
    fused, _, _ = prepare_model(cfg, shipped_model(), tmp_path)
    with pytest.raises(ModelFileError, match='estimator=ms needs a cnn_ms model'):
        prepare_model(dataclasses.replace(cfg, estimator='ms'), fused)


def test_air_level_from_the_model_meta_else_simulated_in_the_air():
    est = load(shipped_model())
    lvl = air_level(est)
    assert lvl['level_n'] == est.meta['training']['air_level_n'] and 'meta' in lvl['source']
    # without the recorded level: the largest MS estimate along the path in the air
    del est.meta['training']['air_level_n']
    lvl = air_level(est, DemoConfig(**SHORT))
    assert 'simulation' in lvl['source'] and lvl['level_n'] == lvl['max_n']
    # the shipped network is trained with in-air windows: ~0 N in the air (measured on this
    # path: mean 0.02 N, max 0.10 N; a contact-only network reads 1.2 N mean)
    assert abs(lvl['mean_n']) < 0.2 and lvl['p99_n'] <= lvl['max_n'] < 0.6, lvl


def test_air_estimate_refuses_a_path_that_touches_the_workpiece():
    with pytest.raises(SimulationError, match='touched the workpiece'):
        air_estimate(load(shipped_model()), DemoConfig(**SHORT), clear_m=-0.002)
