"""End to end, a simulated robot session as a user records it: plain bags under another topic
name (written by rosbags and by the mcap ROS 2 writer, with tf, joint states and diagnostics),
no manifest, no reference sensor -> ``gfe dataset`` -> ``gfe train --labels tared-sensor`` ->
``gfe evaluate`` -> ``gfe replay`` -> the model runs in the force_estimator node.

The model is judged on trials it did not see (hold trials at seven force levels between and
beyond the recorded ones, scored against the simulator's reference sensor): its RMSE must be
within 1.3x of the model trained the simulator's way (the same recordings with their reference
labels and the simulator's contact phases in a manifest)."""

import json

import numpy as np
import pytest

import sim_signals
from grinding_force_estimator.training.dataset import load_trials
from grinding_force_estimator.evaluation import evaluate as E
from grinding_force_estimator.cli import main as gfe
from grinding_force_estimator.io import bags
from grinding_force_estimator.estimator.model_file import load_model
from grinding_force_estimator.io import topics

TOPIC = '/force_torque_sensor_broadcaster/wrench'
SESSION = (((0.5, 4.0, 2.0, 6.0), 501, 'rosbags-v8-mcap'),
           ((1.0, 5.5, 3.0, 0.7), 502, 'rosbags-v9-sqlite3'),
           ((2.5, 0.6, 6.5, 1.5), 503, 'mcap-ros2'))
TEST_LEVELS = (0.8, 1.7, 2.6, 3.5, 4.4, 5.3, 6.2)
EPOCHS = '200'
RATIO = 1.3


def _sim_dataset(d, items, split):
    """The simulator's own layout: one bag per trial with wrist, reference, metadata."""
    entries = []
    (d / split).mkdir(parents=True)
    for name, t in items.items():
        bags.write_bag(d / split / name, {
            topics.WRIST: bags.WrenchSeries(t['stamps'], t['wrist'], 'ft_sensor'),
            topics.REFERENCE: bags.WrenchSeries(t['stamps'], t['reference'], 'worktable')},
            metadata=t['metadata'])
        entries.append({'name': name, 'path': f'{split}/{name}', 'split': split,
                        'metadata': t['metadata']})
    (d / 'manifest.json').write_text(json.dumps({'settings': {}, 'trials': entries}))
    return d


def _hold_trials():
    from grinding_force_estimator.sim.scenarios import TrialSpec, run_trial
    from grinding_force_estimator.sim.sensor import SensorParams
    out = {}
    for i, f in enumerate(TEST_LEVELS):
        r = run_trial(TrialSpec(kind='hold', force_command_n=f, duration_s=6.0, seed=700 + i,
                                sensor=SensorParams()))
        out[f'hold_{i}'] = {'stamps': r.stamps_ns, 'wrist': r.wrist, 'reference': r.reference,
                            'metadata': r.metadata}
    return out


@pytest.fixture(scope='module')
def session(tmp_path_factory):
    root = tmp_path_factory.mktemp('robot')
    trials, recorded = {}, []
    for k, (levels, seed, writer) in enumerate(SESSION):
        t = sim_signals.profile_trial(levels, seed, hold_s=3.0)
        trials[f'trial_{k}'] = t
        recorded.append(sim_signals.write_foreign(root / f'session_{k}', writer,
                                                  (TOPIC, t['stamps'], t['wrist'])))
    return {'root': root, 'trials': trials, 'bags': recorded}


@pytest.fixture(scope='module')
def trained(session):
    root = session['root']
    assert gfe(['dataset', *map(str, session['bags']), '--out', str(root / 'ds'),
                '--wrench-topic', TOPIC, '--labels', 'tared-sensor']) == 0
    assert gfe(['train', '--data', str(root / 'ds'), '--model', 'cnn_ms', '--labels',
                'tared-sensor', '--out', str(root / 'robot.npz'), '--epochs', EPOCHS]) == 0
    _sim_dataset(root / 'sim', session['trials'], 'train')
    assert gfe(['train', '--data', str(root / 'sim'), '--model', 'cnn_ms', '--out',
                str(root / 'sim.npz'), '--epochs', EPOCHS]) == 0
    return root / 'robot.npz', root / 'sim.npz'


@pytest.mark.slow
def test_robot_session_to_a_model_as_good_as_the_simulators(session, trained, capsys):
    root = session['root']
    robot, sim = trained
    model = load_model(robot)
    assert model.meta['training']['labels'] == 'tared-sensor'
    manifest = json.loads((root / 'ds' / 'manifest.json').read_text())
    assert len(manifest['trials']) == 12             # every contact of the three bags
    js = root / 'metrics.json'
    assert gfe(['evaluate', '--model', str(robot), '--data', str(root / 'ds'), '--json',
                str(js)]) == 0
    metrics = json.loads(js.read_text())
    assert metrics['labels'] == 'tared-sensor' and 0 < metrics['overall']['rmse'] < 1.5
    out = root / 'replayed'
    assert gfe(['replay', str(session['bags'][0]), '--out', str(out), '--wrench-topic', TOPIC,
                '--model', str(robot)]) == 0
    assert 'estimates' in capsys.readouterr().out      # the summary: stdout
    n = session['trials']['trial_0']['stamps'].size
    assert len(bags.read_bag(out, require=(topics.FILTERED,)).series[
        topics.FILTERED]) == n
    # judged on unseen hold trials against the reference sensor
    held = load_trials(_sim_dataset(root / 'held', _hold_trials(), 'test'), split='test')
    res = E.evaluate_trials({'robot': model, 'sim': load_model(sim)}, held)
    a, b = res['robot']['overall']['rmse'], res['sim']['overall']['rmse']
    print(f'unseen hold trials: RMSE robot session {a:.3f} N, simulator dataset {b:.3f} N, '
          f'ratio {a / b:.2f}')
    assert a <= RATIO * b, (a, b)


@pytest.mark.ros
@pytest.mark.slow
def test_the_model_runs_in_the_node_remapped_to_the_recorded_topic(session, trained,
                                                                   tmp_path):
    """The node, its input remapped to the bag's topic, loads the model and publishes what
    the offline replay computes."""
    from geometry_msgs.msg import WrenchStamped
    from conftest_ros import Collector, RosSession, node_log, start_node, stop_process
    from grinding_force_estimator.nodes.conversions import messages_to_arrays
    from grinding_force_estimator.nodes.bag_player import publish_bag
    from grinding_force_estimator.evaluation.replay import estimate_series
    robot, _ = trained
    t = session['trials']['trial_1']
    bag = bags.write_bag(tmp_path / 'part', {TOPIC: bags.WrenchSeries(
        t['stamps'][:2000], t['wrist'][:2000], 'tool0')})
    proc = start_node('grinding_force_estimator.nodes.force_estimator', [
        '-p', f'model_path:={robot}', '-r', f'ft_sensor/wrench:={TOPIC}',
        '-p', 'input_reliability:=reliable', '-p', 'input_depth:=5000',
        '-p', 'output_depth:=5000', '-p', 'max_silence:=10.0'],
        log_path=tmp_path / 'node.log')
    ros = RosSession('robot_session_test')
    try:
        col = Collector(ros, WrenchStamped, '/ft_sensor/wrench_filtered')
        ros.spin_in_background()
        assert ros.spin_until(lambda: col.sub.get_publisher_count() > 0, timeout=60), \
            node_log(proc)
        assert publish_bag(bag, topics=[TOPIC], depth=5000, wait_subscribers=60) == 2000
        ros.spin_until(lambda: len(col) >= 2000, timeout=90)
        msgs = col.take()
        assert len(msgs) == 2000, node_log(proc)
        stamps, values = messages_to_arrays(msgs)
        order = np.argsort(stamps, kind='stable')
        _, expect, _ = estimate_series(load_model(robot), t['stamps'][:2000],
                                       t['wrist'][:2000], 'tool0')
        np.testing.assert_allclose(values[order][:, 2], expect[:, 2], rtol=0, atol=1e-12)
    finally:
        ros.close()
        code = stop_process(proc)
    assert code == 0, node_log(proc)
