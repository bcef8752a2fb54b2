"""The demo's scenario (demo/config.py): validation with clear errors, the four run specs,
the path of the letter."""

import pytest

from grinding_force_estimator.demo.config import DemoConfig, runs_for, sensor_error
from grinding_force_estimator.errors import ConfigError


def test_config_validation_names_the_bad_value():
    with pytest.raises(ConfigError, match='strokes=4'):
        DemoConfig(strokes=4)
    with pytest.raises(ConfigError, match="estimator='x'"):
        DemoConfig(estimator='x')
    with pytest.raises(ConfigError, match='feed_m_per_s=0.1'):
        DemoConfig(feed_m_per_s=0.1)
    with pytest.raises(ConfigError, match='force_command_n=nan'):
        DemoConfig(force_command_n=float('nan'))
    with pytest.raises(ConfigError, match="lockstep='yes'"):
        DemoConfig(lockstep='yes')
    with pytest.raises(ConfigError, match='settle_s=-1'):
        DemoConfig(settle_s=-1)


def test_runs_for_the_four_runs_with_the_configured_offset():
    specs = runs_for(DemoConfig())
    assert [(s['feedback'], s['offset_n']) for s in specs] == [
        ('conventional', 0.0), ('estimated', 0.0), ('conventional', 2.0), ('estimated', 2.0)]
    assert [s['name'] for s in runs_for(DemoConfig(offset_n=1.5))] == [
        'conventional_no_offset', 'estimated_no_offset', 'conventional_offset_1.5N',
        'estimated_offset_1.5N']


def test_a_drift_adds_its_runs():
    specs = runs_for(DemoConfig(drift_n_per_s=0.05))
    assert [s['name'] for s in specs][4:] == ['conventional_drift_0.05Nps',
                                              'estimated_drift_0.05Nps']
    assert [(s['offset_n'], s['drift_n_per_s']) for s in specs][::2] == [
        (0.0, 0.0), (2.0, 0.0), (0.0, 0.05)]
    assert [sensor_error(s) for s in specs] == ['clean'] * 2 + ['offset'] * 2 + ['drift'] * 2
    with pytest.raises(ConfigError, match='drift_n_per_s=nan'):
        DemoConfig(drift_n_per_s=float('nan'))


def test_path_and_its_duration_follow_the_letter_and_the_feed():
    one, three = DemoConfig(strokes=1), DemoConfig()
    assert len(one.path().strokes) == 1 and len(three.path().strokes) == 3
    assert three.path_duration_s() == pytest.approx(three.path().length_m() / 0.005)
    slow = DemoConfig(feed_m_per_s=0.0025)
    assert slow.path_duration_s() == pytest.approx(2 * three.path_duration_s())
    d = three.to_dict()
    assert d['preston_params'] == three.preston_params.to_dict() and d['strokes'] == 3


def test_select_runs_picks_and_repeats_by_name():
    from grinding_force_estimator.demo.config import select_runs
    cfg = DemoConfig()
    assert select_runs(cfg) == runs_for(cfg)
    got = select_runs(cfg, ['estimated_no_offset'], 3)
    assert [r['name'] for r in got] == [f'estimated_no_offset_{i}' for i in (1, 2, 3)]
    assert all(r['feedback'] == 'estimated' and r['offset_n'] == 0.0 for r in got)
    with pytest.raises(ConfigError, match=r"runs \['estimated'\]: expected names among"):
        select_runs(cfg, ['estimated'])
    with pytest.raises(ConfigError, match='repeat=0: must be an integer >= 1'):
        select_runs(cfg, None, 0)
    # busy loops: an idle reference of each run first, without them
    got = select_runs(cfg, ['estimated_no_offset'], 2, busy=2)
    assert [(r['name'], r['busy']) for r in got] == [
        ('estimated_no_offset_idle', 0), ('estimated_no_offset_1', 2),
        ('estimated_no_offset_2', 2)]
    assert [r['busy'] for r in select_runs(cfg, ['estimated_offset_2N'], 1, 1)] == [0, 1]
    with pytest.raises(ConfigError, match='busy=-1: must be an integer >= 0'):
        select_runs(cfg, None, 1, -1)
