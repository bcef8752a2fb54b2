"""gfe demo: a shortened closed loop (one short stroke) through the real nodes over DDS, and
the demo's analysis on an in-process run."""

import json
import math

import numpy as np
import pytest

from grinding_force_estimator import demo, models

from conftest_ros import REPO

SHIPPED = REPO / 'models' / 'cnn_ms.pt'
SHORT = dict(height_m=0.008, width_m=0.006, strokes=1, lift_m=0.002, settle_s=0.3,
             tail_s=0.2)
KEYS = ('rmse_n', 'mean_error_n', 'max_error_n', 'feedback_rmse_n', 'depth_mean_um',
        'depth_std_um', 'depth_map_max_um', 'real_time_factor', 'late_steps_fraction',
        'real_time_factor_min_diag', 'skipped_wall_s', 'commands_per_step', 'watchdog_trips',
        'controller_missed_states', 'loop_delay_p50_ms', 'loop_delay_max_ms')


def _model(tmp_path):
    if SHIPPED.is_file():
        return SHIPPED
    return models.build_estimator('cnn_ms', seed=0).save(tmp_path / 'untrained.pt')


def _finite(run, keys):
    bad = {k: run.get(k) for k in keys
           if not (isinstance(run.get(k), (int, float)) and math.isfinite(run[k]))}
    assert not bad, bad


def test_config_validation():
    with pytest.raises(Exception, match='strokes=4'):
        demo.DemoConfig(strokes=4)
    with pytest.raises(Exception, match="estimator='x'"):
        demo.DemoConfig(estimator='x')
    specs = demo.runs_for(demo.DemoConfig())
    assert [(s['feedback'], s['offset_n']) for s in specs] == [
        ('conventional', 0.0), ('estimated', 0.0), ('conventional', 2.0), ('estimated', 2.0)]


def test_offline_run_analysis(tmp_path):
    cfg = demo.DemoConfig(**SHORT)
    model_file, est, _ = demo.prepare_model(cfg, _model(tmp_path), tmp_path)
    data = demo.run_offline(cfg, 'conventional', 2.0, models.load_model(model_file))
    m, dmap = demo.analyse(data, cfg)
    _finite(m, KEYS[:7])
    # a +2 N offset on the conventional feedback: it believes 2 N more than there is and
    # presses about 2 N less than commanded (the short stroke's touch-down costs some more)
    assert m['feedback_mean_error_n'] == pytest.approx(2.0, abs=0.3)
    assert -3.0 < m['mean_error_n'] < -1.5
    assert dmap.depth_m.max() > 0


@pytest.mark.ros
@pytest.mark.slow
def test_demo_short_loop_over_dds(tmp_path):
    # lockstep: on a loaded shared host the free-running loop may fall behind real time and
    # go unstable; this test checks the pipeline and its quantities, `gfe demo` measures
    # the free-running loop (docs/demo.md)
    cfg = demo.DemoConfig(**SHORT, lockstep=True)
    out = tmp_path / 'demo'
    specs = [{'name': 'estimated_offset_2N', 'feedback': 'estimated', 'offset_n': 2.0}]
    doc = demo.run_demo(out, cfg, model_path=_model(tmp_path), mode='ros', runs=specs)
    assert [r['name'] for r in doc['runs']] == ['estimated_offset_2N']
    run = doc['runs'][0]
    _finite(run, KEYS)
    assert run['contact_samples'] > 500
    lost = run['lost_samples']
    # the simulator's own topics are complete; a few controller commands or estimates may be
    # missing for a state under host load (counted, not an error of the pipeline)
    assert lost['state'] == lost['wrist'] == lost['reference'] == lost['spindle'] == 0, lost
    assert lost['command'] + lost['filtered'] < 0.02 * run['contact_samples'] * 2, lost
    assert 0.05 < run['real_time_factor'] < 1.5
    assert run['lockstep'] is True and run['watchdog_trips'] == 0
    assert run['commands_per_step'] > 0.95
    cpu = run['cpu_fraction']
    assert set(cpu) == {'fake_ft_sensor', 'force_estimator', 'impedance_controller',
                        'operator'}, cpu
    assert all(math.isfinite(v) and 0 < v < 2.5 for v in cpu.values()), cpu
    # no touch-down assertion: with the 2 N offset fed back and the soft z impedance
    # (150 N/m, kd/kp 0.8 s) the short stroke touches down or not depending on start timing
    assert run['mean_force_n'] is not None and math.isfinite(run['mean_force_n'])
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['runs'][0]['feedback'] == 'estimated'
    assert (out / 'summary.md').read_text().count('estimated_offset_2N') == 1
    for name in ('forces.png', 'depth_maps.png', 'depth_profiles.png'):
        assert (out / name).stat().st_size > 10_000
    from grinding_force_estimator import bags
    bag = bags.read_bag(out / run['bag'], require=(bags.TOPIC_WRIST, bags.TOPIC_REFERENCE))
    assert bag.metadata['run']['name'] == 'estimated_offset_2N'
    assert np.all(np.isfinite(bag.series[bags.TOPIC_REFERENCE].values))
