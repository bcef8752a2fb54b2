"""60-second soak through the real force_estimator node: no loss, no memory growth.

The full version is ``scripts/soak.py`` (10 minutes by default, not in CI).
"""

import importlib.util

import pytest

from conftest_ros import REPO
from grinding_force_estimator.estimator.model_file import save_model

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _soak_module():
    spec = importlib.util.spec_from_file_location('gfe_soak', REPO / 'scripts' / 'soak.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_soak_60s_no_loss_no_growth(tmp_path):
    from grinding_force_estimator.training.network import build_estimator
    model = save_model(tmp_path / 'm.npz', build_estimator('cnn_ms', seed=0))
    res = _soak_module().run_soak(60.0, str(model), bucket_s=10.0, settle_s=10.0)
    print({k: res[k] for k in ('sent', 'received', 'lost')}, res['latency_per_bucket'],
          res['rss_mb'])
    assert res['node_alive_at_end']
    assert res['sent'] == 61000          # 1 s warm-up + 60 s at 1 kHz
    assert res['lost'] == 0, res
    assert res['rss_mb']['growth_after_settle'] < 5.0, res['rss_mb']
