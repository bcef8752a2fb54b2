"""The demo's scenario in this process (demo/offline.py) and its analysis (demo/analysis.py):
one short stroke with the shipped model, with the 2 N wrist offset fed back conventionally and
through the fused estimator."""

import math

import pytest

from grinding_force_estimator.demo.analysis import analyse
from grinding_force_estimator.demo.config import DemoConfig
from grinding_force_estimator.demo.model import load, prepare_model
from grinding_force_estimator.demo.offline import OfflineRunner, run_offline
from grinding_force_estimator.errors import ConfigError

from demo_shared import SHORT, shipped_model

KEYS = ('rmse_n', 'mean_error_n', 'max_error_n', 'feedback_rmse_n', 'depth_mean_um',
        'depth_std_um', 'depth_map_max_um')


@pytest.fixture(scope='module')
def prepared(tmp_path_factory):
    cfg = DemoConfig(**SHORT)
    model_file, _, info = prepare_model(cfg, shipped_model(), tmp_path_factory.mktemp('m'))
    return cfg, model_file, info


def _finite(run, keys):
    bad = {k: run.get(k) for k in keys
           if not (isinstance(run.get(k), (int, float)) and math.isfinite(run[k]))}
    assert not bad, bad


def test_conventional_feedback_believes_the_offset_and_presses_less(prepared):
    cfg, model_file, _ = prepared
    data = run_offline(cfg, 'conventional', 2.0, load(model_file))
    m, dmap = analyse(data, cfg)
    _finite(m, KEYS)
    # a +2 N offset on the conventional feedback: it believes 2 N more than there is and
    # presses about 2 N less than commanded (the short stroke's touch-down costs some more)
    assert m['feedback_mean_error_n'] == pytest.approx(2.0, abs=0.3)
    assert -3.0 < m['mean_error_n'] < -1.5
    assert dmap.depth_m.max() > 0


def test_fused_feedback_removes_the_offset_and_presses_the_command(prepared):
    """Measured on this scenario: the fused estimate's mean error 0.02 N, mean contact force
    2.77 N at a 3 N command; the conventional loop with the same offset 1.99 N and 0.38 N
    (above). The limits sit between the two."""
    cfg, model_file, info = prepared
    assert info['estimator'] == 'fused' and info['kind'] == 'fused'
    data = OfflineRunner().run(cfg, {'name': 'x', 'feedback': 'estimated', 'offset_n': 2.0},
                               model_file, None, None)
    m, dmap = analyse(data, cfg)
    _finite(m, KEYS)
    assert abs(m['feedback_mean_error_n']) < 0.5, m
    assert m['mean_force_n'] > 2.0 and abs(m['mean_error_n']) < 1.0, m
    assert m['mode'] == 'offline' and m['late_steps_fraction'] == 0.0
    assert dmap.depth_m.max() > 0


def test_run_offline_refuses_an_unknown_feedback(prepared):
    cfg, model_file, _ = prepared
    with pytest.raises(ConfigError, match="feedback='raw'"):
        run_offline(cfg, 'raw', 0.0, load(model_file))
