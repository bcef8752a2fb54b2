"""The shipped model ``models/cnn_ms.npz`` and its report ``models/cnn_ms.report.json``, written
by ``gfe reproduce --ship models`` (experiments/ship.py): the model is the CNN+MS(LC) trained
on the calibration data with the law recipe and in-air windows, the report is this file's, and
the model reproduces the recorded test RMSE on freshly simulated trials and ignores a 2 N
offset that fools the 5 Hz low-pass.

The trials are re-simulated from the recorded settings (the simulator is deterministic given
the settings and per-trial seeds), two test trials of case a), one of case b) and one of c),
and scored on every sample of their contact phase, exactly as ``gfe reproduce`` scored them.
Tolerance against the recorded per-trial RMSE: 0.1 % + 1e-4 N. Measured: identical to the last
bit on this machine; the network computes in float32 (relative precision 6e-8, about 1e-6
after its sums), so a changed summation order or a float64 forward pass stays a thousand times
inside it. A changed simulator, feature pipeline or model fails it, and then the shipped model
must be regenerated with ``gfe reproduce --out results/full --ship models``.
"""

import hashlib
import json
from pathlib import Path

import pytest

from grinding_force_estimator.training.dataset import Trial
from grinding_force_estimator.evaluation import evaluate as E
from grinding_force_estimator.experiments.law import LAW_MODEL
from grinding_force_estimator.training.trainer import LAW
from grinding_force_estimator.estimator.forward import count_parameters
from grinding_force_estimator.estimator.model_file import (SHIPPED_MS, load_model,
                                                           shipped_model_path)
from grinding_force_estimator.training.network import build_estimator

MODELS = Path(__file__).resolve().parent.parent / 'models'
REL_TOL, ABS_TOL = 1e-3, 1e-4


@pytest.fixture(scope='module')
def shipped():
    report = json.loads((MODELS / 'cnn_ms.report.json').read_text())
    return load_model(MODELS / 'cnn_ms.npz'), report


def test_shipped_model_is_cnn_ms_lc_and_the_report_is_its_own(shipped):
    est, report = shipped
    assert shipped_model_path(SHIPPED_MS).resolve() == (MODELS / 'cnn_ms.npz').resolve()
    assert est.kind == 'cnn_ms' and est.feature_config.shape == (17, 45)
    assert est.feature_config.drop_low == 5 and est.feature_config.pad_mode == 'reflect'
    parameters = count_parameters(est.arch)
    assert 4000 < parameters < 6000
    tr = est.meta['training']
    assert tr['epochs'] == LAW.epochs and tr['air_windows'] is True
    assert tr['dataset'] == 'calibration' and tr['shift_bands'] == LAW.shift_bands
    # the report describes this file: its hash, its size, the reproduction's in-air model
    assert report['sha256'] == hashlib.sha256((MODELS / 'cnn_ms.npz').read_bytes()).hexdigest()
    assert report['parameters'] == parameters == tr['parameters']
    assert report['reproduction_model'] == LAW_MODEL and report['kind'] == est.kind
    assert report['feature_config'] == est.feature_config.to_dict()


def _fresh_trial(dataset_settings, name):
    from grinding_force_estimator.sim import datasets as D
    from grinding_force_estimator.sim.scenarios import run_trial
    settings = D.resolve_settings(dataset_settings['dataset'], **{
        k: v for k, v in dataset_settings.items() if k in D.DEFAULTS})
    assert settings == dataset_settings, 'the simulator resolves the recorded settings ' \
        'differently now: regenerate the shipped model (gfe reproduce --ship models)'
    spec = {n: s for n, _, s in D.trial_plan(settings)}[name]
    r = run_trial(spec)
    return Trial(name=name, split='test', wrist=r.wrist[:, 2], reference=r.reference[:, 2],
                   stamps_ns=r.stamps_ns, contact_ns=tuple(r.metadata['contact_phase_ns']),
                   metadata=r.metadata)


@pytest.mark.slow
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


@pytest.mark.slow
def test_shipped_model_ignores_the_offset_that_fools_the_low_pass(shipped):
    """A fresh Data2 trial (2 N software offset after the tare), scored as the reproduction
    does. Measured on the first two such trials: the shipped model 0.29 and 0.36 N RMSE, the
    5 Hz low-pass 1.96 and 2.00 N; the limits sit between."""
    est, report = shipped
    rec = report['test']['b']
    name = sorted(rec['trials'])[0]
    trial = _fresh_trial(rec['settings'], name)
    assert trial.metadata['offset_n'] == 2.0
    got = E.evaluate_trials({'m': est, 'lpf': build_estimator('lpf')}, [trial],
                            stride=report['eval_stride'])
    assert got['m']['overall']['rmse'] < 0.6, got['m']['overall']
    assert got['lpf']['overall']['rmse'] > 1.5, got['lpf']['overall']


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
