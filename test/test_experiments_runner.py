"""``gfe reproduce --quick`` (experiments/runner.py): the whole pipeline end to end (simulate,
train, evaluate, report, tables, figures), its report schema, numbers checked against the
trained model files, and the one result of the quick run that is robust: the MS models are
not fooled by the 2 N offsets of cases b) and c), the raw-force models are."""

import json
import math

import pytest

from grinding_force_estimator.training.dataset import load_trials
from grinding_force_estimator.evaluation import evaluate as E
from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.experiments import law, runner
from grinding_force_estimator.experiments.air import AIR_MODEL
from grinding_force_estimator.experiments.low_band import ablation_model
from grinding_force_estimator.experiments.paper import PAPER
from grinding_force_estimator.experiments.tared import TARED_MODEL
from grinding_force_estimator.estimator.model_file import load_model

CASES = ('a', 'b', 'c', 'd')
MODELS = ('lpf', 'fnn', 'cnn', 'fnn_ms', 'cnn_ms', 'fused')
LAG_MODELS = MODELS
METHODS = ('cnn', 'cnn_stft', 'cnn_mfcc', 'cnn_ms_all', 'cnn_ms_lc')
METHOD_KINDS = {'cnn': 'cnn', 'cnn_stft': 'cnn_stft', 'cnn_mfcc': 'cnn_mfcc',
                'cnn_ms_all': 'cnn_ms_all', 'cnn_ms_lc': 'cnn_ms'}


@pytest.fixture(scope='module')
def quick(tmp_path_factory):
    from grinding_force_estimator.cli import main
    out = tmp_path_factory.mktemp('reproduce') / 'quick'
    assert main(['reproduce', '--out', str(out), '--quick', '--jobs', '2']) == 0
    return out, json.loads((out / 'report.json').read_text())


def _finite(x):
    return isinstance(x, (int, float)) and math.isfinite(x)


def _model(out, name):
    return load_model(out / 'cache' / 'models' / f'{name}.npz')


@pytest.mark.slow
def test_quick_report_schema_and_files(quick):
    out, r = quick
    assert r['mode'] == 'quick' and r['schema_version'] == 1
    for key in ('rmse', 'mae', 'max_error'):
        assert set(r[key]) == set(CASES)
        for case in CASES:
            assert set(r[key][case]) == set(MODELS)
            assert all(_finite(v) and v >= 0 for v in r[key][case].values()), (key, case)
    for case in CASES:
        for m in MODELS:   # MAE <= RMSE <= max error, per definition
            assert r['mae'][case][m] <= r['rmse'][case][m] + 1e-9 <= r['max_error'][case][m] + 2e-9
    assert set(r['low_band_deletion']) == {'a', 'c'}
    for case in ('a', 'c'):
        assert set(r['low_band_deletion'][case]) == {str(k) for k in range(6)}
        assert all(_finite(v) for v in r['low_band_deletion'][case].values())
    for case in CASES:
        assert set(r['frequency_methods'][case]) == set(METHODS)
        assert all(_finite(v) for v in r['frequency_methods'][case].values())
        # every model was scored on the same test trials
        trials = {m: set(r['per_trial_rmse'][case][m]) for m in MODELS}
        assert len({frozenset(v) for v in trials.values()}) == 1 and trials['lpf']
    assert r['settings']['epochs'] == runner.QUICK['epochs'] and r['seeds']['training'] == 0
    assert r['settings']['eval_stride'] == runner.QUICK['eval_stride']
    assert set(r['timings']) == {'simulate_s', 'train_features_s', 'train_s', 'evaluate_s',
                                 'hysteresis_s', 'lag_s', 'figures_s', 'simulate_calibration_s',
                                 'train_law_s', 'heldout_s', 'drift_s'}
    assert set(r['drift']['targets']) >= {'air_ratio_max', 'vs_cnn_ms_max'}
    assert (out / 'fig_drift.png').stat().st_size > 0
    fl = r['frequency_floor']
    assert _finite(fl['rmse']) and fl['rmse'] > 0 and fl['test_trials'] >= 1
    assert all(_finite(v['rmse']) for v in fl['per_level'].values())
    assert _finite(r['run_time_s']) and r['run_time_s'] >= sum(r['timings'].values()) - 1
    assert r['hysteresis']['trials'] >= 1 and _finite(r['hysteresis']['residual_mean_n'])
    for name in ('features', 'estimates', 'frequency_methods', 'low_band_deletion',
                 'hysteresis', 'lag'):
        png = out / r['figures'][name]
        assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and png.stat().st_size > 20_000
    lag = r['lag']
    assert lag['trials'] >= 2 and lag['period_s'] == 2.0
    for m in LAG_MODELS:
        assert lag[m]['steps'] >= 2, (m, lag[m])
        assert _finite(lag[m]['delay_90_s']) and _finite(lag[m]['overshoot']), (m, lag[m])
    assert abs(lag['lpf']['delay_90_s']) < 0.2, lag['lpf']   # 5 Hz low-pass: tens of ms
    for case in CASES:
        ts = r['tared_sensor_labels'][case]
        assert _finite(ts['cnn_ms_tared_sensor']) and ts['cnn_ms_tared_sensor'] > 0
        assert ts['ratio'] == pytest.approx(ts['cnn_ms_tared_sensor'] / ts['cnn_ms_reference'],
                                            rel=1e-2)
        assert _finite(r['air_model'][case][AIR_MODEL])
    assert r['training']['fused']['air_level_n'] is not None
    assert r['training']['fused']['kind'] == 'fused'
    # the fused estimator wraps the CNN+MS trained with in-air windows, reported beside cnn_ms
    assert r['training'][AIR_MODEL]['train_windows'] > r['training']['cnn_ms']['train_windows']
    assert r['training']['fused']['fusion']['air_zero'] is True
    assert not list(out.glob('.*tmp*'))   # no partial outputs left behind


@pytest.mark.slow
def test_quick_shipped_models_are_trained_on_the_calibration_data(quick):
    out, r = quick
    law_t = r['training'][law.LAW_MODEL]
    assert law_t['dataset'] == 'calibration' and law_t['shift_bands'] == 3.0
    assert r['training'][law.LAW_FUSED]['fusion']['air_zero'] is True
    entry = r['law_model']
    for case in CASES:
        assert set(entry['cases'][case]) == set(law.COMPARED)
        # the same number as the case tables score for the models both report
        assert entry['cases'][case][AIR_MODEL] == pytest.approx(r['air_model'][case][AIR_MODEL],
                                                                abs=1e-4)
        assert all(_finite(v) for v in entry['cases'][case].values())
    cal = entry['calibration_test']
    assert set(cal['levels'][law.LAW_MODEL]) == {'1', '3', '5'}
    row = cal['levels'][law.LAW_MODEL]['3']
    assert _finite(row['rmse']) and _finite(row['bias']) and row['trials'] == 1
    tables = (out / 'tables.md').read_text()
    assert '| 3 | ' in tables and f'{row["rmse"]:.3f} / {row["bias"]:+.3f}' in tables
    h = r['heldout_levels']
    assert h['settings']['quick'] and set(h['pooled']) == {'levels', 'continuous'}
    assert '## Held-out force levels' in tables and 'CNN+MS against the targets' in tables
    png = out / 'fig_heldout_calibration.png'
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and png.stat().st_size > 20_000


@pytest.mark.slow
def test_quick_tables_and_claims_follow_the_numbers(quick):
    out, r = quick
    tables = (out / 'tables.md').read_text()
    row = [ln for ln in tables.splitlines() if ln.startswith('| b) Data2')]
    assert len(row) == 1
    cells = [c.strip() for c in row[0].strip('|').split('|')][1:]
    paper = PAPER['rmse']['b']['cnn_ms']
    assert cells[MODELS.index('cnn_ms')] == f'{r["rmse"]["b"]["cnn_ms"]:.3f} ({paper:.3f})'
    assert cells[MODELS.index('fused')] == f'{r["rmse"]["b"]["fused"]:.3f} (-)'
    assert '## Lag' in tables and 'tared-sensor labels' in tables
    assert 'trained with in-air windows' in tables
    p, a = r['patterns'], r['rmse']['a']
    assert len(p) == 15
    assert p['a: CNN <= FNN <= LPF']['holds'] == (a['cnn'] <= a['fnn'] <= a['lpf'])
    for case in ('b', 'c'):
        c = r['rmse'][case]
        for m, title in (('fnn_ms', 'FNN+MS'), ('cnn_ms', 'CNN+MS')):
            assert p[f'{case}: {title} <= 0.25 x LPF']['holds'] == (c[m] <= 0.25 * c['lpf'])
            assert p[f'{case}: {title} <= 0.3 x CNN']['holds'] == (c[m] <= 0.3 * c['cnn'])
    lb = r['low_band_deletion']['c']
    for k in range(1, 6):
        assert p[f'c: low-band deletion k={k} at least 3x better than k=0']['holds'] == \
            (3 * lb[str(k)] <= lb['0'])
    held = sum(v['holds'] for v in p.values())
    assert tables.count('\n- [x] ') == held and tables.count('\n- [ ] ') == 15 - held


@pytest.mark.slow
def test_quick_numbers_are_the_trained_models_scores(quick):
    """Each column is backed by the model it names: the ablation's k removes k low bands,
    the methods' models are of their kind, and case a) scored afresh from the model files
    gives the report's numbers."""
    out, r = quick
    for k in range(6):
        assert _model(out, ablation_model(k)).feature_config.drop_low == k
    for meth, kind in METHOD_KINDS.items():
        assert _model(out, kind).kind == kind, meth
    assert _model(out, TARED_MODEL).meta['training']['labels'] == 'tared-sensor'
    assert _model(out, AIR_MODEL).meta['training']['air_windows'] is True
    names = ('cnn', 'cnn_ms', 'cnn_ms_all', TARED_MODEL, AIR_MODEL)
    trials = load_trials(out / 'cache' / 'data1', split='test')
    got = E.evaluate_trials({n: _model(out, n) for n in names}, trials,
                            stride=r['settings']['eval_stride'])
    rmse = {n: round(got[n]['overall']['rmse'], 4) for n in names}
    assert r['rmse']['a']['cnn'] == rmse['cnn'] == r['frequency_methods']['a']['cnn']
    assert r['rmse']['a']['cnn_ms'] == rmse['cnn_ms'] == r['low_band_deletion']['a']['5']
    assert r['frequency_methods']['a']['cnn_ms_lc'] == rmse['cnn_ms']
    assert r['low_band_deletion']['a']['0'] == rmse['cnn_ms_all']
    assert r['tared_sensor_labels']['a']['cnn_ms_tared_sensor'] == rmse[TARED_MODEL]
    assert r['air_model']['a'][AIR_MODEL] == rmse[AIR_MODEL]


@pytest.mark.slow
def test_quick_ms_models_ignore_the_offset_raw_models_do_not(quick):
    _, r = quick
    for case in ('b', 'c'):
        rm = r['rmse'][case]
        assert rm['lpf'] > 1.5 and rm['cnn'] > 1.5 and rm['fnn'] > 1.5, rm   # 2 N offset
        assert rm['cnn_ms'] < 0.75 * rm['lpf'], rm
        assert rm['fnn_ms'] < 0.75 * rm['lpf'], rm


def test_reproduce_refuses_bad_jobs(tmp_path):
    with pytest.raises(ConfigError, match='jobs=0'):
        runner.run(tmp_path / 'x', quick=True, jobs=0)
    with pytest.raises(ConfigError, match='jobs=True'):
        runner.run(tmp_path / 'x', quick=True, jobs=True)
    assert not (tmp_path / 'x').exists()


def test_only_reruns_standalone_steps_into_the_existing_report(tmp_path):
    import shutil
    from conftest_ros import REPO
    with pytest.raises(ConfigError, match=r'--only training: only these steps run alone'):
        runner.select_steps(['training'])
    names = [s.name for s in runner.select_steps(['frequency floor'])]
    assert names == ['calibration data', 'frequency floor']
    with pytest.raises(ConfigError, match='needs an existing report'):
        runner.run(tmp_path / 'none', steps=(), merge=True)
    shutil.copy(REPO / 'results' / 'full' / 'report.json', tmp_path / 'report.json')
    before = json.loads((tmp_path / 'report.json').read_text())
    floor = {'rmse': 0.3, 'bias': 0.01, 'n': 10, 'train_trials': 80, 'test_trials': 26,
             'degree': 3, 'coefficients': [0, 0, 0, 0], 'stride': 25,
             'per_level': {'1': {'rmse': 0.2, 'bias': 0.0, 'trials': 2}}}
    step = runner.Step('frequency floor', lambda r: {'frequency_floor': floor}, 'floor_s')
    report = runner.run(tmp_path, steps=(step,), merge=True)
    after = json.loads((tmp_path / 'report.json').read_text())
    assert after == report and after['frequency_floor'] == floor
    kept = lambda r: {k: v for k, v in r.items() if k not in ('frequency_floor', 'timings')}
    assert kept(after) == kept(before)
    assert set(after['timings']) == set(before['timings']) | {'floor_s'}
    tables = (tmp_path / 'tables.md').read_text()
    assert "The simulator's floor" in tables and 'RMSE 0.300 N' in tables
    with pytest.raises(ConfigError, match="is a 'full' run"):
        runner.run(tmp_path, quick=True, steps=(step,), merge=True)
