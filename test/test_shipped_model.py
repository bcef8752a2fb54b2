"""The shipped model ``models/cnn_ms.pt``: it loads, is the paper's CNN+MS(LC), and reproduces
the test RMSE recorded in ``models/cnn_ms.report.json`` on freshly simulated trials.

The trials are re-simulated from the recorded Data1 settings (the simulator is deterministic
given the settings and per-trial seeds), two test trials of case a) and one of case c), and
scored on every sample of their contact phase, exactly as ``gfe reproduce`` scored them.
Tolerance: 2 % of the recorded per-trial RMSE + 0.005 N (room for floating-point differences
between machines; a changed simulator or feature pipeline shows up as a much larger change,
and then the shipped model must be regenerated with ``gfe reproduce --out results/full
--ship models``).
"""

import json
from pathlib import Path

import pytest

from grinding_force_estimator import evaluation as E, training as T
from grinding_force_estimator.models import load_model, shipped_model_path

MODELS = Path(__file__).resolve().parent.parent / 'models'
REL_TOL, ABS_TOL = 0.02, 0.005


@pytest.fixture(scope='module')
def shipped():
    report = json.loads((MODELS / 'cnn_ms.report.json').read_text())
    return load_model(MODELS / 'cnn_ms.pt'), report


def test_shipped_model_is_cnn_ms_lc(shipped):
    est, report = shipped
    assert shipped_model_path().resolve() == (MODELS / 'cnn_ms.pt').resolve()
    assert est.kind == 'cnn_ms' and est.feature_config.shape == (17, 45)
    assert est.feature_config.drop_low == 5 and est.feature_config.pad_mode == 'reflect'
    assert 4000 < report['parameters'] < 6000
    assert report['training']['epochs'] == 1000
    for case in 'abcd':
        assert report['test'][case]['overall']['rmse'] > 0


def _fresh_trial(dataset_settings, name):
    from grinding_force_estimator.sim import datasets as D
    from grinding_force_estimator.sim.scenarios import run_trial
    settings = D.resolve_settings(dataset_settings['dataset'], **{
        k: v for k, v in dataset_settings.items() if k in D.DEFAULTS})
    assert settings == dataset_settings, 'the simulator resolves the recorded settings ' \
        'differently now: regenerate the shipped model (gfe reproduce --ship models)'
    spec = {n: s for n, _, s in D.trial_plan(settings)}[name]
    r = run_trial(spec)
    return T.Trial(name=name, split='test', wrist=r.wrist[:, 2], reference=r.reference[:, 2],
                   stamps_ns=r.stamps_ns, contact_ns=tuple(r.metadata['contact_phase_ns']),
                   metadata=r.metadata)


@pytest.mark.parametrize('case,index', [('a', 0), ('a', -1), ('c', 2)])
def test_shipped_model_reproduces_recorded_rmse(shipped, case, index):
    est, report = shipped
    rec = report['test'][case]
    name = sorted(rec['trials'])[index]
    trial = _fresh_trial(rec['settings'], name)
    got = E.evaluate_trials({'m': est}, [trial], stride=report['eval_stride'])['m']
    want = rec['trials'][name]
    assert got['overall']['n'] == want['n']
    assert got['overall']['rmse'] == pytest.approx(want['rmse'], rel=REL_TOL, abs=ABS_TOL)
