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


def test_shipped_model_reads_about_zero_in_the_air(shipped):
    """Trained with in-air windows: held in the air with the spindle running it reads ~0 N
    (a contact-only network reads about 1.1 N), which the fused contact gate relies on."""
    import numpy as np
    from grinding_force_estimator.sim.physics import GrinderParams, GrindingSim
    from grinding_force_estimator.sim.sensor import FTSensorModel, SensorParams
    est, report = shipped
    tr = est.meta['training']
    assert tr['air_windows'] is True and tr['air_train_windows'] > 1000
    assert abs(tr['air_level_n']) < 0.2
    sim = GrindingSim(GrinderParams(start_height_m=0.005), seed=4,
                      sensor=FTSensorModel(SensorParams(), seed=4))
    u = sim.hold_force()
    wrist = []
    for k in range(2500):
        if k == 500:
            sim.tare()
        s = sim.step(u)
        assert s.reference[2] < 0.01
        wrist.append(s.wrist[2])
    ms = est.estimate_signal(np.asarray(wrist[500:]))
    assert abs(float(np.median(ms))) < 0.2 and float(np.percentile(ms, 99)) < 0.5
