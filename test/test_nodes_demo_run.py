"""The demo over DDS (nodes/demo_run.py, nodes/demo_operator.py): a shortened closed loop (one
short stroke) through the real nodes, and the pure parts of the run (the environment of the
children, the discovery range around the operator's initialisation, the forward fill of lost
samples)."""

import json
import math
import os

import numpy as np
import pytest

from grinding_force_estimator.io import bags
from grinding_force_estimator.demo.config import DemoConfig
from grinding_force_estimator.demo.session import run_demo
from grinding_force_estimator.nodes import demo_operator, demo_run

from demo_shared import SHORT, shipped_model
from grinding_force_estimator.io import topics

KEYS = ('rmse_n', 'mean_error_n', 'max_error_n', 'feedback_rmse_n', 'depth_mean_um',
        'depth_std_um', 'depth_map_max_um', 'real_time_factor', 'late_steps_fraction',
        'real_time_factor_min_diag', 'skipped_wall_s', 'commands_per_step', 'watchdog_trips',
        'controller_missed_states', 'loop_delay_p50_ms', 'loop_delay_max_ms')


def _finite(run, keys):
    bad = {k: run.get(k) for k in keys
           if not (isinstance(run.get(k), (int, float)) and math.isfinite(run[k]))}
    assert not bad, bad


def test_child_env_sets_the_domain_and_localhost_discovery_without_touching_ours():
    before = dict(os.environ)
    env = demo_run._child_env(57)
    assert env['ROS_DOMAIN_ID'] == '57' and env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert env['PYTHONUNBUFFERED'] == '1' and env['RMW_IMPLEMENTATION']
    assert dict(os.environ) == before


def test_scoped_environ_sets_the_variables_only_inside_the_block(monkeypatch):
    key, rmw = 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'RMW_IMPLEMENTATION'
    monkeypatch.setenv(key, 'SUBNET')
    monkeypatch.delenv(rmw, raising=False)
    with demo_operator._scoped_environ(**{key: 'LOCALHOST', rmw: 'rmw_x'}):
        assert os.environ[key] == 'LOCALHOST' and os.environ[rmw] == 'rmw_x'
    assert os.environ[key] == 'SUBNET' and rmw not in os.environ
    monkeypatch.delenv(key)
    with pytest.raises(RuntimeError, match='inside'):
        with demo_operator._scoped_environ(**{key: 'LOCALHOST'}):
            raise RuntimeError('inside')
    assert key not in os.environ


def test_busy_loops_run_inside_the_block_and_are_stopped_after():
    from grinding_force_estimator.errors import ConfigError
    with demo_run.BusyLoops(2) as busy:
        pids = [p.pid for p in busy.procs]
        assert len(pids) == 2 and all(p.poll() is None for p in busy.procs)
        assert all(demo_run._cpu_s(pid) is not None for pid in pids)
    assert busy.procs == [] and all(demo_run._cpu_s(pid) is None for pid in pids)
    with pytest.raises(ConfigError, match='busy=-1: must be an integer 0..64'):
        demo_run.RosRunner(busy=-1)
    assert demo_run.RosRunner(busy=2).notes(DemoConfig())[0].startswith('BUSY: 2 busy-loop')


def test_fill_takes_the_previous_sample_for_a_lost_one():
    a = np.array([[1.0, 2.0], [np.nan, np.nan], [3.0, 4.0], [np.nan, 5.0]])
    np.testing.assert_array_equal(demo_operator.fill(a), [[1, 2], [1, 2], [3, 4], [3, 4]])
    np.testing.assert_array_equal(demo_operator.fill(np.array([1.0, np.nan, np.nan, 2.0])),
                                  [1, 1, 1, 2])
    assert np.isnan(a[1]).all()                     # a copy, the input is untouched
    # lost first samples (a starved recorder, --busy): the first one received, so that the
    # depth map never gets NaN (before: 'depth_map: force_n has non-finite values')
    np.testing.assert_array_equal(demo_operator.fill(np.array([np.nan, np.nan, 2.0, np.nan])),
                                  [2, 2, 2, 2])
    assert np.isnan(demo_operator.fill(np.full(3, np.nan))).all()


@pytest.mark.ros
@pytest.mark.slow
def test_demo_short_loop_over_dds(tmp_path):
    # lockstep: on a loaded shared host the free-running loop may fall behind real time and
    # go unstable; this test checks the pipeline and its quantities, `gfe demo` measures
    # the free-running loop (docs/demo.md)
    cfg = DemoConfig(**SHORT, lockstep=True)
    out = tmp_path / 'demo'
    specs = [{'name': 'estimated_offset_2N', 'feedback': 'estimated', 'offset_n': 2.0}]
    env = dict(os.environ)
    runner = demo_run.RosRunner()
    doc = run_demo(out, cfg, model_path=shipped_model(), runner=runner, runs=specs)
    # this process's environment is as it was (the run's domain went to the children only)
    assert dict(os.environ) == env
    assert doc['mode'] == 'ros lockstep' and doc['notes'][0].startswith('LOCKSTEP')
    assert [r['name'] for r in doc['runs']] == ['estimated_offset_2N']
    run = doc['runs'][0]
    _finite(run, KEYS)
    assert run['contact_samples'] > 500
    assert runner.last_operator is not None and len(runner.last_operator.raw['state']) > 2000
    assert runner.last_operator.domain_id == run['domain_id']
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
    # it touched down and pressed: the fused estimator learned the 2 N offset in the air and
    # the loop pressed about the 3 N command (measured over DDS: mean contact force 2.84 N,
    # fed-back force 0.05 N above the reference, above 2 N in 1400 of the 1409 contact
    # samples, twice; in process 2.77 N and 0.02 N). With the offset fed back unremoved the
    # same stroke presses 0.4 N on average, above 0.2 N in 42 % of the contact samples, and
    # the feedback is 2 N high (test_demo_offline.py): the limits sit between the two.
    assert run['mean_force_n'] > 2.0 and abs(run['feedback_mean_error_n']) < 0.5, run
    with np.load(str(out / run['bag']) + '.npz') as z:
        path_start_ns = int(z['path_start_ns'])
    ref = bags.read_bag(out / run['bag']).series[topics.REFERENCE]
    t = (ref.stamps_ns - path_start_ns) * 1e-9
    (t0, t1), = cfg.path().stroke_windows_s(cfg.feed_m_per_s)
    contact = (t >= t0 + cfg.settle_s) & (t <= t1)
    assert contact.sum() > 500 and (ref.values[contact, 2] > 1.0).mean() > 0.9
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['runs'][0]['feedback'] == 'estimated'
    assert (out / 'summary.md').read_text().count('estimated_offset_2N') == 1
    for name in ('forces.png', 'depth_maps.png', 'depth_profiles.png'):
        assert (out / name).stat().st_size > 10_000
    bag = bags.read_bag(out / run['bag'], require=(topics.WRIST, topics.REFERENCE))
    assert bag.metadata['run']['name'] == 'estimated_offset_2N'
    assert np.all(np.isfinite(bag.series[topics.REFERENCE].values))
    for node in ('fake_ft_sensor', 'force_estimator', 'impedance_controller'):
        assert (out / 'logs' / f'estimated_offset_2N_{node}.log').is_file()
